"""Processes around the control core, a package per concern, imported only downward:

- ``cli``: the ``tdcr`` command; imports the package a subcommand runs, when it runs it.
- ``live`` (the control-core process) and ``console`` (the web page): the processes.
- ``studies``: experiments, reports and the residual analysis, offline.
- ``loop`` (the closed loop, step by step or compiled), ``records`` (run logs, Rerun) and
  ``wire`` (the bus protocol and transport): what the ones above share.
"""


def software_version() -> str:
    """``tdcr-console X.Y.Z`` as installed (run logs record it)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return "tdcr-console " + version("tdcr-console")
    except PackageNotFoundError:
        return "tdcr-console (not installed)"
