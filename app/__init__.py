"""Processes around the control core: the control loop, the command line."""


def software_version() -> str:
    """``tdcr-console X.Y.Z`` as installed (run logs record it)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return "tdcr-console " + version("tdcr-console")
    except PackageNotFoundError:
        return "tdcr-console (not installed)"
