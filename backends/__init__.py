"""sdflang's code generators: one C-like emitter, a dialect table per target, real preludes."""

from .emitter import TARGETS, Options, emit

__all__ = ["TARGETS", "Options", "emit"]
