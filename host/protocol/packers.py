"""Precompiled packers for the DBC's messages: the per-tick codec path without cantools' generic
encode / decode.

The DBC (``protocol/softloop.dbc``) stays the only description of every message: at import the
codec hands each cantools message to :func:`compile_message`, which reads its signals' start
bits, lengths, signedness, scaling and multiplexing and generates Python source for one encoder
per multiplexer value and one decoder per message, compiled once. A payload is handled as one
little-endian integer (``int.from_bytes`` / ``int.to_bytes``), so a signal is a shift and a mask.

What compiles: every signal little-endian and an integer (no float signals), at most one
multiplexer (no nested multiplexing), the multiplexer without scaling, every conversion
cantools' identity or linear one. Anything else returns None from :func:`compile_message` and
stays on cantools. The results are those of cantools, bit-exact:

- ``encoder(mux)(*raw)`` == ``message.encode({...}, scaling=False, strict=False)`` for raw
  integer values in each field's range (a value outside it raises OverflowError, as cantools'
  does; the mux value of a table the message does not have raises KeyError when the encoder is
  looked up);
- ``decode(data, scaling)`` == ``message.decode(data, decode_choices=False, scaling=scaling)``
  for a payload of the message's length, or None where cantools raises (a multiplexer value
  outside the table) or the length differs.

``tests/test_packers.py`` compares both with cantools on random values for every message of the
DBC that compiles.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

from cantools.database.conversion import (
    BaseConversion,
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
    NamedSignalConversion,
)


@dataclass
class MessagePacker:
    """The compiled encoders and decoders of one message.

    ``signals[mux]`` is the call order of ``encoder(mux)``: the names of the signals present
    for that multiplexer value (every signal when the message has no multiplexer, whose only
    key is then None), in the DBC's order, without the multiplexer itself.
    """

    name: str
    frame_id: int
    length: int
    multiplexer: str | None
    signals: dict[int | None, tuple[str, ...]]
    source: str = field(repr=False)  # the generated code (for reading, and for error messages)
    _encoders: dict[int | None, Callable[..., bytes]] = field(repr=False)
    decode_raw: Callable[[bytes], dict | None] = field(repr=False)
    decode_scaled: Callable[[bytes], dict | None] = field(repr=False)

    def encoder(self, mux: int | None = None) -> Callable[..., bytes]:
        """The encoder for multiplexer value ``mux`` (None for a message without one): raw
        integer values of :attr:`signals` ``[mux]``, positional, in that order -> payload."""
        try:
            return self._encoders[mux]
        except KeyError:
            raise KeyError(f"{self.name} has no multiplexer value {mux!r} "
                           f"(the DBC's: {sorted(k for k in self._encoders if k is not None)})") from None

    def encode(self, raw: dict) -> bytes:
        """Payload of a ``{signal: raw integer}`` dict holding the multiplexer (if any) and the
        signals of its value (as cantools' ``encode(raw, scaling=False, strict=False)``)."""
        mux = None if self.multiplexer is None else raw[self.multiplexer]
        return self.encoder(mux)(*(raw[n] for n in self.signals[mux]))

    def decode(self, data: bytes, scaling: bool = True) -> dict | None:
        """``{signal: value}`` of a payload (raw integers, or scaled as cantools scales), or None
        for a payload of another length or a multiplexer value outside the table."""
        return (self.decode_scaled if scaling else self.decode_raw)(data)


def _effective_conversion(conv):
    """The conversion cantools applies when decoding with ``decode_choices=False``."""
    if isinstance(conv, NamedSignalConversion):
        return BaseConversion.factory(scale=conv.scale, offset=conv.offset, choices=None, is_float=conv.is_float)
    return conv


def _compilable(msg) -> str | None:
    """None when ``msg`` compiles, else why not."""
    if getattr(msg, "is_container", False):
        return "a container message"
    muxes = [s for s in msg.signals if s.is_multiplexer]
    if len(muxes) > 1:
        return "more than one multiplexer"
    for s in msg.signals:
        if s.byte_order != "little_endian":
            return f"signal {s.name} is big-endian"
        if s.conversion.is_float:
            return f"signal {s.name} is a float"
        if not isinstance(_effective_conversion(s.conversion),
                          (IdentityConversion, LinearIntegerConversion, LinearConversion)):
            return f"signal {s.name} has a conversion of type {type(s.conversion).__name__}"
        if s.start + s.length > 8 * msg.length:
            return f"signal {s.name} runs past the payload"
        if s.multiplexer_signal is not None and (not muxes or s.multiplexer_signal != muxes[0].name):
            return f"signal {s.name} is multiplexed by {s.multiplexer_signal} (nested multiplexing)"
        if s.multiplexer_signal is not None and s.multiplexer_ids is None:
            return f"signal {s.name} has a multiplexer signal but no multiplexer ids"
    if muxes:
        m = muxes[0]
        if m.multiplexer_ids is not None:
            return "a multiplexed multiplexer"
        if not isinstance(_effective_conversion(m.conversion), IdentityConversion):
            return f"the multiplexer {m.name} is scaled"
    return None


def compile_message(msg) -> MessagePacker | None:
    """Compile a cantools message's packers, or None when it is not of the supported kind (see
    the module's docstring); the reason is then in :func:`why_not`."""
    if _compilable(msg) is not None:
        return None
    consts: dict = {"_OverflowError": OverflowError}
    lines: list[str] = []
    mux_sig = next((s for s in msg.signals if s.is_multiplexer), None)
    mux_values: list[int | None]
    if mux_sig is None:
        mux_values = [None]
    else:
        mux_values = sorted({i for s in msg.signals if s.multiplexer_ids for i in s.multiplexer_ids})

    def present(mux):
        """The signals of this multiplexer value in cantools' decode order: the root ones
        (the multiplexer among them) in DBC order, then the multiplexed ones in DBC order."""
        root = [s for s in msg.signals if s.multiplexer_signal is None]
        sub = [s for s in msg.signals if s.multiplexer_signal is not None and mux in s.multiplexer_ids]
        return root + sub

    def field_expr(s) -> str:
        mask = (1 << s.length) - 1
        v = f"(x >> {s.start} & {mask})" if s.start else f"(x & {mask})"
        if s.is_signed:
            sign = 1 << (s.length - 1)
            v = f"(({v} ^ {sign}) - {sign})"
        return v

    def scaled_expr(s, v: str) -> str:
        conv = _effective_conversion(s.conversion)
        if isinstance(conv, IdentityConversion):
            return v
        k = len(consts)
        consts[f"_k{k}"] = conv.scale
        consts[f"_o{k}"] = conv.offset
        return f"{v} * _k{k} + _o{k}"  # cantools: raw_value * self.scale + self.offset

    signals: dict[int | None, tuple[str, ...]] = {}
    enc_names: dict[int | None, str] = {}
    for mux in mux_values:
        sigs = [s for s in present(mux) if not s.is_multiplexer]
        signals[mux] = tuple(s.name for s in sigs)
        fname = f"_enc_{'x' if mux is None else mux}"
        enc_names[mux] = fname
        args = [f"v{i}" for i in range(len(sigs))]
        lines.append(f"def {fname}({', '.join(args)}):")
        checks = []
        terms = []
        for a, s in zip(args, sigs):
            lo, hi = ((-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed
                      else (0, (1 << s.length) - 1))
            checks.append(f"{lo} <= {a} <= {hi}")
            val = f"({a} & {(1 << s.length) - 1})" if s.is_signed else a
            terms.append(f"{val} << {s.start}" if s.start else val)
        if mux_sig is not None:
            terms.append(f"{mux} << {mux_sig.start}" if mux_sig.start else str(mux))
        if checks:
            lines.append(f"    if not ({' and '.join(checks)}):")
            names = ", ".join(repr(n) for n in signals[mux])
            lines.append(f"        _overflow({msg.name!r}, ({names},), ({', '.join(args)},))")
        lines.append(f"    return ({' | '.join(terms) if terms else '0'}).to_bytes({msg.length}, 'little')")

    for scaled in (False, True):
        fname = "_dec_scaled" if scaled else "_dec_raw"
        lines.append(f"def {fname}(data):")
        lines.append(f"    if len(data) != {msg.length}:")
        lines.append("        return None")
        lines.append("    x = int.from_bytes(data, 'little')")

        def dict_src(mux) -> str:
            items = []
            for s in present(mux):
                v = "m" if s.is_multiplexer else field_expr(s)
                items.append(f"{s.name!r}: {scaled_expr(s, v) if scaled and not s.is_multiplexer else v}")
            return "{" + ", ".join(items) + "}"

        if mux_sig is None:
            lines.append(f"    return {dict_src(None)}")
        else:
            lines.append(f"    m = {field_expr(mux_sig)}")
            for mux in mux_values:
                lines.append(f"    if m == {mux}:")
                lines.append(f"        return {dict_src(mux)}")
            lines.append("    return None")

    src = "\n".join(lines) + "\n"
    consts["_overflow"] = _overflow
    code = compile(src, f"<packers for {msg.name} from the DBC>", "exec")
    ns = dict(consts)
    exec(code, ns)  # noqa: S102 - our own generated source, from the DBC's signal layout
    return MessagePacker(name=msg.name, frame_id=msg.frame_id, length=msg.length,
                         multiplexer=None if mux_sig is None else mux_sig.name, signals=signals, source=src,
                         _encoders={m: ns[enc_names[m]] for m in mux_values},
                         decode_raw=ns["_dec_raw"], decode_scaled=ns["_dec_scaled"])


def why_not(msg) -> str | None:
    """Why :func:`compile_message` returns None for ``msg`` (None when it compiles)."""
    return _compilable(msg)


def _overflow(message: str, names: tuple, values: tuple) -> None:
    for n, v in zip(names, values):
        if not isinstance(v, int):
            raise TypeError(f"{message}.{n}: a raw value is an int, got {type(v).__name__} {v!r}")
    raise OverflowError(f"{message}: a raw value is outside its signal's range: "
                        + ", ".join(f"{n}={v}" for n, v in zip(names, values)))


@lru_cache(maxsize=8)
def compile_database(db) -> dict[int, MessagePacker]:
    """``{frame_id: MessagePacker}`` for every message of ``db`` that compiles (cached per
    database object, compiled once: shared, do not modify it)."""
    out = {}
    for msg in db.messages:
        p = compile_message(msg)
        if p is not None:
            out[msg.frame_id] = p
    return out
