"""A config dataclass as a formatter lays it out: a field wrapped over lines, a tool directive."""

from dataclasses import dataclass


@dataclass(frozen=True)
class Wrapped:
    long: tuple = (
        1,
        2,  # a meaning on the wrapped line
    )
    plain: int = 0  # plain meaning
    skipped: int = 1  # fmt: skip
