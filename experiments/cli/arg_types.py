"""argparse `type=` converters for numeric options: each rejects what the run cannot use (NaN, inf,
out of range) while parsing, so the error names the option ("argument --vx: must be a finite
number, got 'nan'") before anything runs."""

from __future__ import annotations

import argparse
import math


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def _int(text: str) -> int:
    if len(text) > 40:  # int() of a huge digit string is slow and the value out of every range
        raise argparse.ArgumentTypeError(f"{text[:20]!r}... is not an integer of at most 40 digits")
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def finite_float(text: str) -> float:
    """Any finite number."""
    return _float(text)


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def nonnegative_float(text: str) -> float:
    """A finite number >= 0."""
    value = _float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def nonnegative_int(text: str) -> int:
    """An integer >= 0."""
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


def bounded_int(low: int, high: int):
    """A converter for integers in [low, high] (a size-like option's documented bound)."""
    def convert(text: str) -> int:
        value = _int(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be an integer in [{low}, {high}], got {text!r}")
        return value

    convert.__name__ = f"integer in [{low}, {high}]"
    return convert


def positive_int_list(text: str) -> tuple[int, ...]:
    """Comma-separated integers >= 1 ("20,55,100"), at least one."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise argparse.ArgumentTypeError(f"needs comma-separated integers >= 1, got {text!r}")
    values = []
    for part in parts:
        try:
            values.append(positive_int(part))
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentTypeError(f"{exc} (in {text!r})") from None
    return tuple(values)


DEFAULT_MAX_FILE_MB = 1024.0  # qp.npz_archive.DEFAULT_MAX_FILE_BYTES, in MiB


MAX_FILE_MB = float(2**20)  # 1 TiB: beyond any QP file, and within an int of bytes


def _file_mb(text: str) -> float:
    value = positive_float(text)
    if value > MAX_FILE_MB:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_FILE_MB:g} (1 TiB), got {text!r}")
    return value


def add_max_file_argument(parser: argparse.ArgumentParser) -> None:
    """`--max-file-mb`: the limit on what a QP file may inflate to, checked before reading it."""
    parser.add_argument("--max-file-mb", type=_file_mb, default=DEFAULT_MAX_FILE_MB,
                        help="refuse a QP file whose members inflate to more than this many MiB "
                             "(checked from the archive's directory before anything is read)")


def max_file_bytes(args: argparse.Namespace) -> int:
    """`--max-file-mb` in bytes."""
    return int(args.max_file_mb * 2**20)
