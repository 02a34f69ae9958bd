"""The project's exception tree.

    ArcasError
    ├── ConfigError          a setting or config file is wrong (message says which and how to fix it)
    ├── SchemaError          a message payload cannot be decoded or does not validate
    │   └── UnknownMessageType
    ├── BusError             the Zenoh session cannot be opened or used
    └── DataFileError        a data file (detections, labels, calibration) is malformed: file, line, field

Services catch ``SchemaError`` at the bus boundary, count it by reason and go on.
"""


class ArcasError(Exception):
    """Root of every error raised on purpose by ARCAS code."""


class ConfigError(ArcasError):
    """A configuration value or file is invalid."""


class SchemaError(ArcasError):
    """A payload is not a valid ARCAS message.

    ``reason`` is a short, stable identifier used as a rejection counter name
    (for example ``"not_msgpack"`` or ``"invalid_fields"``).
    """

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class UnknownMessageType(SchemaError):
    """The header names a message type or schema version this build does not know."""


class BusError(ArcasError):
    """The Zenoh session could not be opened or a declaration failed."""


class DataFileError(ArcasError):
    """A data file read by a tool is malformed. The message names the file, the line and the field."""

    def __init__(self, path: object, line: int | None, detail: str) -> None:
        where = f"{path}:{line}" if line is not None else f"{path}"
        super().__init__(f"{where}: {detail}")
        self.path = path
        self.line = line
        self.detail = detail
