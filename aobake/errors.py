"""Domain errors. The library raises these; the CLI turns them into one-line messages."""


class AobakeError(Exception):
    """Base of every error aobake reports to a user (exit code 2 in the CLI)."""


class InputError(AobakeError):
    """A mesh or image given as input cannot be read or is not usable."""


class ConfigError(AobakeError):
    """A setting or configuration file holds a value that is not allowed."""


class BackendUnavailable(AobakeError):
    """An optional backend (EGL/GL, Dask) cannot be imported or started."""


class OutputError(AobakeError):
    """An output file or folder cannot be written."""


class BackendError(AobakeError):
    """A backend that did start failed while working: a GL error after a pass, an OpenImageIO
    operation on data already in memory, a C extension that crashed in its worker process
    (xatlas, see aobake.unwrap)."""
