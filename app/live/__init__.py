"""The control-core process: the loop (``core``), its pacing and bus (``core_process``), its
timing and scheduling. Nothing here is imported by a console."""
