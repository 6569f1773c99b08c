"""What a run leaves behind: the ``tdcr-run/1`` log (CONVENTIONS.md) and the Rerun
recording, for live runs and studies alike."""
