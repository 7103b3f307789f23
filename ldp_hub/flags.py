"""Flag values: draccus's number decoders, made to refuse booleans.

YAML reads `--episodes=true` as True, which int() and float() take for 1, so draccus would run
a command with a flag the user mistyped. Registered by `ldp-hub` before it parses a command's
flags, and before a policy spec's overrides are decoded.
"""

from __future__ import annotations

import typing
from functools import partial

from draccus.parsers import decoding
from draccus.utils import DecodingError

_NUMBER_DECODERS = {int: decoding.decode_int, float: partial(decoding.decode_from_init, float)}
_registered = False


def _refusing_booleans(kind: type):
    """draccus's decoder for `kind` (int or float), refusing booleans."""

    def decode(raw_value, path):
        if isinstance(raw_value, bool):
            raise DecodingError(path, f"Couldn't parse '{str(raw_value).lower()}' into a number ({kind.__name__})")
        return _NUMBER_DECODERS[kind](raw_value, path)

    return decode


def use_strict_numbers() -> None:
    """Make draccus refuse booleans for int and float fields (flags, config files, policy overrides).
    Registers once per process; later calls do nothing."""
    global _registered
    if _registered:
        return
    _registered = True
    for kind in _NUMBER_DECODERS:
        decoding.decode.register(kind, _refusing_booleans(kind))
    decoding.get_decoding_fn.cache_clear()  # it caches the decoder found for each type


def decode_options(cls: type, options: dict, where: str) -> dict:
    """`options` for dataclass `cls`, each decoded as its field's declared type as draccus decodes
    a flag (a list for a tuple, an int for a float); a value of another type is refused with a
    ValueError naming the field and `where` it came from. Keys that are not fields pass as given."""
    use_strict_numbers()
    hints = typing.get_type_hints(cls)
    out = {}
    for key, value in options.items():
        try:
            out[key] = decoding.decode(hints[key], value) if key in hints else value
        except DecodingError as err:
            raise ValueError(f"{key}={value!r} {where}: {err.message.strip()}") from None
    return out
