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


class Field(str):
    """A setting's field name inside a SettingError's message (`resolution`, `max_distance`)."""


class SettingError(ConfigError):
    """A setting's value, or a rule between settings, is not allowed.

    parts : the message as plain text and Field pieces, so that each front end names a setting
        its own way (the command line by the flag as typed, a config file by its field);
        str() names them by field
    owner : the settings class whose declaration names the fields (aobake.config)
    """

    def __init__(self, *parts: str, owner: type | None = None) -> None:
        self.parts = parts
        self.owner = owner
        super().__init__(self.render(str))

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(str(p) for p in self.parts if isinstance(p, Field))

    def render(self, spell) -> str:
        """The message with each Field spelled by `spell(field name)`."""
        return "".join(spell(str(p)) if isinstance(p, Field) else p for p in self.parts)
