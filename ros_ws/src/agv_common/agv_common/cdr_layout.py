"""Precompiled CDR layouts: the hot publishers' fast encoder.

A node publishes the same message shape 400 times a second: the same type, the same strings
(frame ids, joint names) and the same sequence lengths; only the stamp and the numbers change.
:class:`FixedLayout` walks the type store's definition of the type once for such a shape and
records where every numeric field lands in the little-endian CDR buffer (XCDR1 as rmw_fastrtps
and rosbags write it: each primitive aligned to its size from the start of the payload, strings
and sequences with a uint32 length). Encoding a sample then copies a template and writes the
float64 fields as contiguous runs through one numpy view, the other fields with ``struct``: no
message objects are built. Each layout checks itself at construction against the type store's
own serializer on a probe message (a definition it cannot lay out, or any difference, raises
:class:`LayoutError`), so the bytes are those every ROS 2 node reads; the tests also decode them
with rclpy's deserializer.
"""

from __future__ import annotations

import struct

import numpy as np
from rosbags.interfaces import Nodetype

_FORMAT = {"bool": "?", "byte": "B", "char": "B", "int8": "b", "uint8": "B", "int16": "h",
           "uint16": "H", "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q",
           "float32": "f", "float64": "d"}
_STAMP = struct.Struct("<iI")
ENCAPSULATION = b"\x00\x01\x00\x00"     # CDR, little endian


class LayoutError(ValueError):
    """The message type (or the given shape) cannot be laid out as a fixed CDR buffer."""


class FixedLayout:
    """The CDR layout of one message shape of ``type_name`` (e.g. 'sensor_msgs/msg/Imu').

    ``strings`` fixes the value of every string field by dotted path ('header.frame_id' defaults
    to ''), ``sequences`` the content of string sequences (a list of str) and the length of numeric
    sequences (an int). The numeric fields other than ``header.stamp`` are the *leaves*: the
    float64 leaves in declaration order form the ``floats`` vector of :meth:`encode` (arrays
    flattened), every other numeric leaf is one entry of ``others``, in declaration order.
    """

    def __init__(self, store, type_name: str, strings: dict | None = None, sequences: dict | None = None):
        self.type_name = type_name
        self._store = store
        self._strings = dict(strings or {})
        self._sequences = dict(sequences or {})
        self._payload = bytearray()
        self.float_paths: list[tuple[str, int]] = []      # (path, count) in order
        self.other_paths: list[tuple[str, str, int]] = []  # (path, type, count)
        self._float_leaves: list[tuple[int, int]] = []    # (payload offset, count)
        self._others: list[tuple[int, struct.Struct, int]] = []
        self._stamp_offset = None
        self._used: set[str] = set()
        self._walk(type_name, "")
        unused = (set(self._strings) | set(self._sequences)) - self._used
        if unused:
            raise LayoutError(f"{type_name} has no string/sequence field {sorted(unused)}")
        self.n_floats = sum(n for _, n in self._float_leaves)
        self._runs = self._float_runs()
        self._template = bytes(ENCAPSULATION + self._payload)
        self._self_check()

    # --- layout -----------------------------------------------------------------------------------
    def _align(self, size: int) -> None:
        self._payload += b"\x00" * ((-len(self._payload)) % size)

    def _string(self, value: str) -> None:
        data = value.encode() + b"\x00"
        self._align(4)
        self._payload += struct.pack("<I", len(data)) + data

    def _numeric(self, path: str, typ: str, count: int) -> None:
        fmt = _FORMAT.get(typ)
        if fmt is None:
            raise LayoutError(f"{self.type_name}.{path}: type {typ} has no fixed layout")
        size = struct.calcsize(fmt)
        if count:
            self._align(size)
        offset = len(self._payload)
        if path == "header.stamp.sec" or (path == "clock.sec" and self.type_name.endswith("/Clock")):
            self._stamp_offset = offset
        elif path in ("header.stamp.nanosec", "clock.nanosec") and self._stamp_offset is not None:
            pass
        elif typ == "float64":
            self.float_paths.append((path, count))
            self._float_leaves.append((offset, count))
        else:
            self.other_paths.append((path, typ, count))
            self._others.append((offset, struct.Struct("<" + fmt * count), count))
        self._payload += b"\x00" * (size * count)

    def _walk(self, type_name: str, prefix: str) -> None:
        for name, (kind, desc) in self._store.get_msgdef(type_name).fields:
            path = prefix + name
            if kind == Nodetype.NAME:
                self._walk(desc, path + ".")
            elif kind == Nodetype.BASE:
                if desc[0] == "string":
                    self._used.add(path)
                    self._string(self._strings.get(path, ""))
                else:
                    self._numeric(path, desc[0], 1)
            elif kind == Nodetype.ARRAY:
                (sub_kind, sub), count = desc
                if sub_kind != Nodetype.BASE or sub[0] == "string":
                    raise LayoutError(f"{self.type_name}.{path}: arrays of {sub} are not laid out")
                self._numeric(path, sub[0], count)
            elif kind == Nodetype.SEQUENCE:
                (sub_kind, sub), _ = desc
                if sub_kind != Nodetype.BASE:
                    raise LayoutError(f"{self.type_name}.{path}: sequences of {sub} are not laid out")
                if path not in self._sequences:
                    raise LayoutError(f"{self.type_name}.{path}: give the sequence's length or content")
                self._used.add(path)
                value = self._sequences[path]
                self._align(4)
                if sub[0] == "string":
                    self._payload += struct.pack("<I", len(value))
                    for s in value:
                        self._string(str(s))
                else:
                    self._payload += struct.pack("<I", int(value))
                    self._numeric(path, sub[0], int(value))
            else:
                raise LayoutError(f"{self.type_name}.{path}: field kind {kind} is not laid out")
        if prefix == "" and self._stamp_offset is None and any(
                p.startswith("header.") for p, _ in self.float_paths):
            raise LayoutError(f"{self.type_name}: header without a stamp")

    def _float_runs(self):
        """Contiguous runs of float64 leaves: (payload offset, index of the first float, count)."""
        runs = []
        start = 0
        for offset, count in self._float_leaves:
            if runs and runs[-1][0] + 8 * runs[-1][2] == offset:
                runs[-1][2] += count
            else:
                runs.append([offset, start, count])
            start += count
        return [tuple(run) for run in runs]

    # --- encoding ---------------------------------------------------------------------------------
    def encode(self, stamp_ns: int, floats, others=()) -> bytes:
        """The CDR bytes of one sample: ``stamp_ns`` into header.stamp (or Clock.clock), ``floats``
        (n_floats float64 values in leaf order), ``others`` (one value per other leaf: a scalar, or
        a sequence for an array leaf)."""
        buf = bytearray(self._template)
        if self._stamp_offset is not None:
            _STAMP.pack_into(buf, 4 + self._stamp_offset, stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
        values = np.asarray(floats, dtype="<f8")
        if values.shape != (self.n_floats,):
            raise LayoutError(f"{self.type_name}: expected {self.n_floats} floats, got shape {values.shape}")
        if self.n_floats:
            raw = memoryview(buf)
            flat = values.tobytes()
            for off, first, n in self._runs:
                raw[4 + off:4 + off + 8 * n] = flat[8 * first:8 * (first + n)]
        if len(others) != len(self._others):
            raise LayoutError(f"{self.type_name}: expected {len(self._others)} other values, got {len(others)}")
        for (off, packer, count), value in zip(self._others, others):
            if count == 1:
                packer.pack_into(buf, 4 + off, value)
            else:
                packer.pack_into(buf, 4 + off, *value)
        return bytes(buf)

    # --- self check -------------------------------------------------------------------------------
    def _self_check(self) -> None:
        """Encode a probe (distinct values in every leaf) and compare with the type store's bytes."""
        floats = np.arange(1, self.n_floats + 1, dtype=float) * 1.25
        others = []
        for _, typ, count in self.other_paths:
            vals = [(i % 2 == 0) if typ == "bool" else (i + 3) % 100 for i in range(count)]
            others.append(vals[0] if count == 1 else vals)
        stamp = 1_234_567_890_123
        mine = self.encode(stamp, floats, others)
        msg = self._probe(self.type_name, "", floats, others, stamp, [0], [0])
        theirs = bytes(self._store.serialize_cdr(msg, self.type_name))
        if mine != theirs:
            raise LayoutError(f"{self.type_name}: the compiled layout differs from the type store's CDR")

    def _probe(self, type_name, prefix, floats, others, stamp, fi, oi):
        cls = self._store.types[type_name]
        kwargs = {}
        for name, (kind, desc) in self._store.get_msgdef(type_name).fields:
            path = prefix + name
            if kind == Nodetype.NAME:
                if path in ("header.stamp", "clock"):
                    kwargs[name] = self._store.types[desc](sec=stamp // 1_000_000_000,
                                                           nanosec=stamp % 1_000_000_000)
                else:
                    kwargs[name] = self._probe(desc, path + ".", floats, others, stamp, fi, oi)
            elif kind == Nodetype.BASE and desc[0] == "string":
                kwargs[name] = self._strings.get(path, "")
            elif kind == Nodetype.SEQUENCE and desc[0][1][0] == "string":
                kwargs[name] = list(self._sequences[path])
            else:
                typ = desc[0] if kind == Nodetype.BASE else desc[0][1][0]
                count = 1 if kind == Nodetype.BASE else (desc[1] if kind == Nodetype.ARRAY
                                                         else int(self._sequences[path]))
                if typ == "float64":
                    vals = floats[fi[0]:fi[0] + count]
                    fi[0] += count
                    kwargs[name] = float(vals[0]) if kind == Nodetype.BASE else np.array(vals)
                else:
                    val = others[oi[0]]
                    oi[0] += 1
                    kwargs[name] = val if kind == Nodetype.BASE else np.array(
                        val, dtype=bool if typ == "bool" else np.dtype(_numpy_type(typ)))
        return cls(**kwargs)


def _numpy_type(typ: str) -> str:
    return {"byte": "uint8", "char": "uint8"}.get(typ, typ)
