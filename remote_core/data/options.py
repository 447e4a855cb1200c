"""Reader options declared as data, next to each reader, so a front end can offer them.

A reader lists the keyword options a user may set from outside (``remote convert`` flags) as
``OPTIONS: tuple[ReaderOption, ...]`` on its class. A ``ReaderOption`` says how the option looks
on a command line (flag, value type, count, metavar, choices, help) and how a command-line value
becomes the reader's keyword value (``convert``). Nothing here knows argparse: the CLI reads these
declarations and builds its own flags.

Options several readers take (frame rate, intrinsics, crop) are declared once below and put into
each reader's ``OPTIONS`` by reference. ``collect_options`` merges the declarations of a
format -> reader mapping into one entry per option name, with the formats that take it.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any, ClassVar, Protocol

import numpy as np


@dataclass(frozen=True)
class ReaderOption:
    """One keyword option of a reader, as a command line offers it.

    Attributes:
        name: the keyword the reader's ``__init__`` takes (e.g. "K").
        flag: the command-line flag, "--" and lower-case words joined by "-" (e.g. "--intrinsics").
        help: what the value is, with its unit and the reader's default.
        value_type: parses one command-line word (``float``, ``int``, ``str``).
        nargs: how many words the flag takes; None for one.
        metavar: the value's name(s) in the help (one per word when ``nargs`` is set).
        choices: the allowed values, or None for any.
        convert: the parsed value (one item, or a list of ``nargs`` items) -> the keyword value;
            None keeps the parsed value.
        off_flag: a flag without a value that sets the keyword to ``off_value`` (e.g.
            "--no-crop"); it cannot be given together with ``flag``.
        off_value: the keyword value ``off_flag`` sets.
        off_help: the help for ``off_flag``.
    """

    name: str
    flag: str
    help: str
    value_type: Callable[[str], Any] = str
    nargs: int | None = None
    metavar: str | tuple[str, ...] | None = None
    choices: tuple[Any, ...] | None = None
    convert: Callable[[Any], Any] | None = None
    off_flag: str | None = None
    off_value: Any = None
    off_help: str = ""

    def __post_init__(self) -> None:
        for flag in (self.flag, self.off_flag):
            if flag is not None and not (flag.startswith("--") and len(flag) > 2):
                raise ValueError(f"option {self.name!r}: flag {flag!r} must start with '--'")
        if isinstance(self.metavar, tuple) and len(self.metavar) != self.nargs:
            raise ValueError(
                f"option {self.name!r}: {len(self.metavar)} metavar names for nargs={self.nargs}"
            )

    def keyword_value(self, value: Any) -> Any:
        """The reader's keyword value for the parsed command-line ``value``."""
        return value if self.convert is None else self.convert(value)

    def same_flags(self, other: ReaderOption) -> bool:
        """Whether ``other`` offers this option the same way (all but the help texts agree)."""
        return replace(self, help="", off_help="") == replace(other, help="", off_help="")


@dataclass(frozen=True)
class CollectedOption:
    """One option name across readers: its declaration, the formats taking it, merged help.

    ``help`` and ``off_help`` end with the formats in brackets; where readers word the help
    differently, each format's text is kept ("tum: ...; nepose: ...").
    """

    option: ReaderOption
    formats: tuple[str, ...]
    help: str
    off_help: str


class OptionReader(Protocol):
    """A reader class as `collect_options` sees it: its declared ``OPTIONS`` (and, being a
    class, ``__name__`` and the ``__init__`` that takes them). Every
    `remote_core.data.sequence.Sequence` reader is one."""

    OPTIONS: ClassVar[tuple[ReaderOption, ...]]


def intrinsics_matrix(values: list[float]) -> np.ndarray:
    """(fx, fy, cx, cy) in pixels -> the 3x3 pinhole K (float64)."""
    fx, fy, cx, cy = values
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def crop_square(values: list[int]) -> tuple[int, int, int]:
    """(x, y, size) in pixels -> the crop tuple the readers take."""
    x, y, size = values
    return x, y, size


FPS = ReaderOption(
    name="fps",
    flag="--fps",
    help="frames/s for the stamps of a dataset without time stamps",
    value_type=float,
    metavar="F",
)
INTRINSICS = ReaderOption(
    name="K",
    flag="--intrinsics",
    help="pinhole intrinsics in pixels at the source resolution",
    value_type=float,
    nargs=4,
    metavar=("FX", "FY", "CX", "CY"),
    convert=intrinsics_matrix,
)
CROP = ReaderOption(
    name="crop",
    flag="--crop",
    help="square crop in pixels (default: centred square, x 420-1500 at 1920x1080)",
    value_type=int,
    nargs=3,
    metavar=("X", "Y", "SIZE"),
    convert=crop_square,
    off_flag="--no-crop",
    off_value=None,
    off_help="keep the full frame",
)


def _keyword_parameters(reader: type[OptionReader]) -> set[str]:
    parameters = inspect.signature(reader.__init__).parameters.values()
    return {p.name for p in parameters if p.kind is inspect.Parameter.KEYWORD_ONLY}


def _merged_help(texts: list[tuple[str, str]]) -> str:
    """One help line from (format, text) pairs: the text once if all agree, else per format."""
    formats = ", ".join(fmt for fmt, _ in texts)
    if len({text for _, text in texts}) == 1:
        return f"{texts[0][1]} [{formats}]"
    return "; ".join(f"{fmt}: {text}" for fmt, text in texts)


def collect_options(formats: Mapping[str, type[OptionReader]]) -> tuple[CollectedOption, ...]:
    """Every option the readers of ``formats`` (name -> reader class with ``OPTIONS``) declare,
    once per name, in first-declared order.

    Raises ValueError naming the reader when a declared name is not a keyword-only parameter of
    its ``__init__``, when two readers declare one name with different flags or values, or when
    two names share a flag.
    """
    first: dict[str, ReaderOption] = {}
    takers: dict[str, list[str]] = {}
    helps: dict[str, list[tuple[str, str]]] = {}
    off_helps: dict[str, list[tuple[str, str]]] = {}
    flag_owner: dict[str, str] = {}
    for fmt, reader in formats.items():
        keywords = _keyword_parameters(reader)
        for option in reader.OPTIONS:
            if option.name not in keywords:
                raise ValueError(
                    f"{reader.__name__} ({fmt}) declares option {option.name!r}, but its "
                    f"__init__ takes no keyword-only parameter {option.name!r}"
                )
            if option.name in first:
                if not first[option.name].same_flags(option):
                    raise ValueError(
                        f"{reader.__name__} ({fmt}) declares option {option.name!r} unlike "
                        f"{', '.join(takers[option.name])} (flag, type, count or conversion "
                        "differ); reuse one ReaderOption"
                    )
            else:
                for flag in (option.flag, option.off_flag):
                    if flag is None:
                        continue
                    if flag in flag_owner:
                        raise ValueError(
                            f"{reader.__name__} ({fmt}): flag {flag} of option {option.name!r} "
                            f"is already the flag of option {flag_owner[flag]!r}"
                        )
                    flag_owner[flag] = option.name
                first[option.name] = option
                takers[option.name], helps[option.name], off_helps[option.name] = [], [], []
            takers[option.name].append(fmt)
            helps[option.name].append((fmt, option.help))
            off_helps[option.name].append((fmt, option.off_help))
    return tuple(
        CollectedOption(
            option=option,
            formats=tuple(takers[name]),
            help=_merged_help(helps[name]),
            off_help=_merged_help(off_helps[name]) if option.off_flag is not None else "",
        )
        for name, option in first.items()
    )
