"""Errors of the experiments package, all under one root so the command line can turn any of them
into a one-line message. Each message names the input (option, file, path) that is wrong."""


class ExperimentError(Exception):
    """Root of the experiments package's errors."""


class ConfigError(ExperimentError):
    """A run, benchmark or command-line option has a value that cannot be used."""


class CaptureError(ExperimentError):
    """A capture folder or file is missing, empty or malformed; the message names the path."""


class BenchQpError(ExperimentError):
    """Bad benchmark inputs (missing or empty folder, unreadable QP); the message names them."""


class RecordingInputError(ExperimentError):
    """The loop passed the recorder something it cannot record (names the argument)."""


class RecorderClosedError(ExperimentError):
    """A recorder was used after `close` (like writing to a closed file)."""


class RecordingFileError(ExperimentError):
    """A recording file is missing, is not an `.rrd`, or Rerun cannot read it."""


class OutputError(ExperimentError):
    """An output file could not be written (disk full, read-only file system); names the path."""
