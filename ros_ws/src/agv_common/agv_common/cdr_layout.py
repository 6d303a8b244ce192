"""Precompiled CDR layouts: the loop's fast encoder and decoder.

A node publishes and receives the same message shape 400 times a second: the same type, the same
strings (frame ids, joint names) and the same sequence lengths; only the stamp and the numbers
change. :class:`FixedLayout` walks the type store's definition of the type once for such a shape
and records where every numeric field lands in the little-endian CDR buffer (XCDR1 as rmw_fastrtps
and rosbags write it: each primitive aligned to its size from the start of the payload, strings
and sequences with a uint32 length).

Encoding a sample copies a template and writes the float64 fields as contiguous runs, the other
fields with ``struct``; decoding checks the encapsulation, every string and every sequence length
against the layout and reads the numbers back, into a :class:`Decoded` (flat leaves by dotted
path). No message objects are built either way. Bytes of another shape (a foreign publisher's
frame id or joint order) are decoded by the type store's generated code and flattened into the
same :class:`Decoded`, so a node sees one kind of message. Each layout checks itself at
construction against the type store's serializer on a probe message (a definition it cannot lay
out, or any difference, raises :class:`LayoutError`); the tests also round-trip through rclpy.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from rosbags.interfaces import Nodetype

_FORMAT = {"bool": "?", "byte": "B", "char": "B", "int8": "b", "uint8": "B", "int16": "h",
           "uint16": "H", "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q",
           "float32": "f", "float64": "d"}
_STAMP = struct.Struct("<iI")
ENCAPSULATION = b"\x00\x01\x00\x00"     # CDR, little endian
_FLOAT, _OTHER, _STRING = 0, 1, 2
STAMP_PATHS = ("header.stamp", "clock")  # the stamp of a message (std_msgs/Header or a Clock)


class LayoutError(ValueError):
    """The message type (or the given shape) cannot be laid out as a fixed CDR buffer."""


# Kinds of the fields :func:`fields` yields, and the count of a sequence.
MESSAGE, STAMP, STRING, STRINGS, NUMERIC = "message", "stamp", "string", "strings", "numeric"
SEQUENCE = -1
_TIME = "builtin_interfaces/msg/Time"


@dataclass(frozen=True)
class Field:
    """One field of a message definition, by dotted path: a nested MESSAGE (``type`` is its type
    name; its fields follow), the message's STAMP (header.stamp, or a Clock's clock), a STRING, a
    string sequence (STRINGS) or a NUMERIC leaf of primitive ``type`` with ``count`` None (a
    scalar), n (a fixed array) or SEQUENCE (a sequence: its length belongs to the shape)."""

    path: str
    kind: str
    type: str
    count: int | None = None


def fields(store, type_name: str, prefix: str = ""):
    """The fields of ``type_name`` in declaration (= CDR) order, depth first: the one walk over a
    type store's definitions that the layouts, the probe and the flattening share. Raises
    LayoutError on what no fixed layout can hold (arrays of strings, sequences of messages)."""
    for name, (kind, desc) in store.get_msgdef(type_name).fields:
        path = prefix + name
        if kind == Nodetype.NAME:
            if path in STAMP_PATHS and desc == _TIME:
                yield Field(path, STAMP, desc)
            else:
                yield Field(path, MESSAGE, desc)
                yield from fields(store, desc, path + ".")
        elif kind == Nodetype.BASE:
            yield Field(path, STRING if desc[0] == "string" else NUMERIC, desc[0])
        elif kind == Nodetype.ARRAY:
            (sub_kind, sub), count = desc
            if sub_kind != Nodetype.BASE or sub[0] == "string":
                raise LayoutError(f"{type_name}.{name}: arrays of {sub} are not laid out")
            yield Field(path, NUMERIC, sub[0], count)
        elif kind == Nodetype.SEQUENCE:
            (sub_kind, sub), _ = desc
            if sub_kind != Nodetype.BASE:
                raise LayoutError(f"{type_name}.{name}: sequences of {sub} are not laid out")
            yield Field(path, STRINGS if sub[0] == "string" else NUMERIC, sub[0], SEQUENCE)
        else:
            raise LayoutError(f"{type_name}.{name}: field kind {kind} is not laid out")


class Decoded:
    """A received message as flat leaves: ``stamp_ns`` (header.stamp, or a Clock's clock),
    ``floats`` (every float64 leaf in declaration order, an own writable copy) and ``msg[path]``
    for any leaf by dotted path ('pose.pose.position.x', 'drive_torque', 'name', 'mode'): a float,
    a float array view, another number or array, a string or a list of strings."""

    __slots__ = ("stamp_ns", "floats", "others", "strings", "_index")

    def __init__(self, stamp_ns, floats, others, strings, index):
        self.stamp_ns, self.floats, self.others, self.strings, self._index = stamp_ns, floats, others, strings, index

    def __getitem__(self, path: str):
        kind, i = self._index[path]
        if kind == _FLOAT:
            return self.floats[i]
        if kind == _OTHER:
            return self.others[i]
        return self.strings[path]

    def float_paths(self) -> list:
        """The float64 leaves' paths, in order."""
        return [p for p, (kind, _) in self._index.items() if kind == _FLOAT]


class FixedLayout:
    """The CDR layout of one message shape of ``type_name`` (e.g. 'sensor_msgs/msg/Imu').

    ``strings`` fixes the value of every string field by dotted path ('header.frame_id' defaults
    to ''), ``sequences`` the content of string sequences (a list of str) and the length of numeric
    sequences (an int). The numeric fields other than the stamp are the *leaves*: the float64
    leaves in declaration order form the ``floats`` vector of :meth:`encode` (arrays flattened),
    every other numeric leaf is one entry of ``others``, in declaration order.
    """

    def __init__(self, store, type_name: str, strings: dict | None = None, sequences: dict | None = None):
        self.type_name = type_name
        self._store = store
        self._strings = dict(strings or {})
        self._sequences = dict(sequences or {})
        self._payload = bytearray()
        self.float_paths: list[tuple[str, int]] = []      # (path, count) in order
        self.other_paths: list[tuple[str, str, int]] = []  # (path, type, count)
        self.index: dict = {}                              # path -> (kind, int index or slice)
        self._float_leaves: list[tuple[int, int]] = []    # (payload offset, count)
        self._others: list[tuple[int, struct.Struct, int]] = []
        self._checks: list[tuple[int, bytes]] = [(0, ENCAPSULATION[:2])]   # constant byte segments
        self._stamp_offset = None
        self._used: set[str] = set()
        self.n_floats = 0
        self._walk(type_name)
        unused = (set(self._strings) | set(self._sequences)) - self._used
        if unused:
            raise LayoutError(f"{type_name} has no string/sequence field {sorted(unused)}")
        self._runs = self._float_runs()
        self._string_values = {p: self._strings.get(p, "") for p, (k, _) in self.index.items() if k == _STRING}
        self._string_values.update({p: list(v) for p, v in self._sequences.items() if p in self._string_values})
        self._template = bytes(ENCAPSULATION + self._payload)
        self.size = len(self._template)
        self._self_check()

    def float_index(self, path: str) -> int:
        """Index in the ``floats`` vector of the float64 leaf at ``path`` (the first element of an
        array leaf), e.g. ``float_index('twist.twist.linear.x')``: encoders resolve their offsets
        once with it instead of counting leaves by hand."""
        kind, i = self.index.get(path, (None, None))
        if kind != _FLOAT:
            raise LayoutError(f"{self.type_name} has no float64 field {path}")
        return i.start if isinstance(i, slice) else i

    # --- layout -----------------------------------------------------------------------------------
    def _align(self, size: int) -> None:
        self._payload += b"\x00" * ((-len(self._payload)) % size)

    def _string(self, value: str) -> None:
        data = value.encode() + b"\x00"
        self._align(4)
        segment = struct.pack("<I", len(data)) + data
        self._checks.append((4 + len(self._payload), segment))
        self._payload += segment

    def _numeric(self, path: str, typ: str, count: int, scalar: bool) -> None:
        fmt = _FORMAT.get(typ)
        if fmt is None:
            raise LayoutError(f"{self.type_name}.{path}: type {typ} has no fixed layout")
        size = struct.calcsize(fmt)
        if count:
            self._align(size)
        offset = len(self._payload)
        if typ == "float64":
            first = self.n_floats
            self.index[path] = (_FLOAT, first if scalar else slice(first, first + count))
            self.float_paths.append((path, count))
            self._float_leaves.append((offset, count))
            self.n_floats += count
        else:
            self.index[path] = (_OTHER, len(self._others))
            self.other_paths.append((path, typ, count))
            self._others.append((offset, struct.Struct("<" + fmt * count), 0 if scalar else count))
        self._payload += b"\x00" * (size * count)

    def _walk(self, type_name: str) -> None:
        for f in fields(self._store, type_name):
            path = f.path
            if f.kind == MESSAGE:
                continue
            if f.kind == STAMP:
                self._align(4)
                self._stamp_offset = len(self._payload)
                self._payload += b"\x00" * 8
            elif f.kind == STRING:
                self._used.add(path)
                self.index[path] = (_STRING, None)
                self._string(self._strings.get(path, ""))
            elif f.count != SEQUENCE:
                self._numeric(path, f.type, 1 if f.count is None else f.count, scalar=f.count is None)
            else:
                if path not in self._sequences:
                    raise LayoutError(f"{self.type_name}.{path}: give the sequence's length or content")
                self._used.add(path)
                value = self._sequences[path]
                self._align(4)
                length = struct.pack("<I", len(value) if f.kind == STRINGS else int(value))
                self._checks.append((4 + len(self._payload), length))
                self._payload += length
                if f.kind == STRINGS:
                    self.index[path] = (_STRING, None)
                    for text in value:
                        self._string(str(text))
                else:
                    self._numeric(path, f.type, int(value), scalar=False)

    def _float_runs(self):
        """Contiguous runs of float64 leaves: (payload offset, index of the first float, count)."""
        runs = []
        start = 0
        for offset, count in self._float_leaves:
            if runs and runs[-1][0] + 8 * runs[-1][2] == offset:
                runs[-1][2] += count
            elif count:
                runs.append([offset, start, count])
            start += count
        return [tuple(run) for run in runs]

    # --- encoding ---------------------------------------------------------------------------------
    def encode(self, stamp_ns: int, floats, others=()) -> bytes:
        """The CDR bytes of one sample: ``stamp_ns`` into the stamp, ``floats`` (n_floats float64
        values in leaf order), ``others`` (one value per other leaf: a scalar, or a sequence for an
        array leaf)."""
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
            if count:
                packer.pack_into(buf, 4 + off, *value)
            else:
                packer.pack_into(buf, 4 + off, value)
        return bytes(buf)

    # --- decoding ---------------------------------------------------------------------------------
    def decode(self, data: bytes) -> Decoded | None:
        """The message in ``data`` if it has this layout's shape (encapsulation, strings, sequence
        lengths; trailing bytes allowed, as rmw_fastrtps pads), else None."""
        if len(data) < self.size:
            return None
        for off, expected in self._checks:
            if data[off:off + len(expected)] != expected:
                return None
        stamp = 0
        if self._stamp_offset is not None:
            sec, nsec = _STAMP.unpack_from(data, 4 + self._stamp_offset)
            stamp = sec * 1_000_000_000 + nsec
        runs = self._runs
        if len(runs) == 1 and runs[0][2] == self.n_floats:
            floats = np.frombuffer(data, "<f8", self.n_floats, 4 + runs[0][0]).copy()
        else:
            floats = np.empty(self.n_floats)
            for off, first, n in runs:
                floats[first:first + n] = np.frombuffer(data, "<f8", n, 4 + off)
        others = [packer.unpack_from(data, 4 + off) if count else packer.unpack_from(data, 4 + off)[0]
                  for off, packer, count in self._others]
        return Decoded(stamp, floats, others, self._string_values, self.index)

    # --- self check -------------------------------------------------------------------------------
    def _self_check(self) -> None:
        """Encode a probe (distinct values in every leaf), compare with the type store's bytes and
        decode it back."""
        floats = np.arange(1, self.n_floats + 1, dtype=float) * 1.25
        others = []
        for (_, typ, count), (_, _, array) in zip(self.other_paths, self._others):
            vals = [(i % 2 == 0) if typ == "bool" else (i + 3) % 100 for i in range(count)]
            others.append(vals if array else vals[0])
        stamp = 1_234_567_890_123
        mine = self.encode(stamp, floats, others)
        msg = _probe(self._store, self.type_name, self._strings, self._sequences, floats, others, stamp)
        theirs = bytes(self._store.serialize_cdr(msg, self.type_name))
        back = self.decode(mine)
        if mine != theirs or back is None or not np.array_equal(back.floats, floats) or (
                self._stamp_offset is not None and back.stamp_ns != stamp):
            raise LayoutError(f"{self.type_name}: the compiled layout differs from the type store's CDR")


def _probe(store, type_name, strings, sequences, floats, others, stamp):
    """The type store's message with the probe values (to check a layout against)."""
    values: dict = {}
    message_types = {"": type_name}
    float_values, other_values = iter(floats), iter(others)
    for f in fields(store, type_name):
        if f.kind == MESSAGE:
            message_types[f.path] = f.type
        elif f.kind == STAMP:
            values[f.path] = store.types[_TIME](sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000)
        elif f.kind == STRING:
            values[f.path] = strings.get(f.path, "")
        elif f.kind == STRINGS:
            values[f.path] = list(sequences[f.path])
        else:
            count = 1 if f.count is None else (int(sequences[f.path]) if f.count == SEQUENCE else f.count)
            if f.type == "float64":
                vals = [next(float_values) for _ in range(count)]
                values[f.path] = float(vals[0]) if f.count is None else np.array(vals, dtype=float)
            else:
                val = next(other_values)
                dtype = bool if f.type == "bool" else np.dtype({"byte": "uint8", "char": "uint8"}.get(f.type, f.type))
                values[f.path] = val if f.count is None else np.array(val, dtype=dtype)
    return _assemble(store, message_types, values)


def _assemble(store, message_types: dict, values: dict):
    """Build the nested type-store messages bottom up from leaf ``values`` by dotted path;
    ``message_types`` maps each message's path ('' the root) to its type."""
    for path in sorted(message_types, key=lambda p: -(p.count(".") + 1 if p else 0)):
        prefix = path + "." if path else ""
        kwargs = {k[len(prefix):]: v for k, v in values.items()
                  if k.startswith(prefix) and k != path and "." not in k[len(prefix):]}
        values[path] = store.types[message_types[path]](**kwargs)
    return values[""]


def flatten_with_shape(store, type_name: str, msg):
    """A type-store message of any shape as a :class:`Decoded` (the leaves in the same order and
    under the same paths as a layout of its shape would give them), and that shape: (Decoded,
    strings, sequences) with strings and sequences as the arguments of a :class:`FixedLayout`."""
    floats: list = []
    others: list = []
    strings: dict = {}
    sequences: dict = {}
    index: dict = {}
    stamp = 0
    objects = {"": msg}
    for f in fields(store, type_name):
        parent, _, name = f.path.rpartition(".")
        v = getattr(objects[parent], name)
        path = f.path
        if f.kind == MESSAGE:
            objects[path] = v
        elif f.kind == STAMP:
            stamp = int(v.sec) * 1_000_000_000 + int(v.nanosec)
        elif f.kind == STRING:
            index[path], strings[path] = (_STRING, None), v
        elif f.kind == STRINGS:
            index[path], strings[path] = (_STRING, None), list(v)
            sequences[path] = list(v)
        else:
            if f.count == SEQUENCE:
                sequences[path] = len(v)
            if f.type == "float64":
                if f.count is None:
                    index[path] = (_FLOAT, len(floats))
                    floats.append(float(v))
                else:
                    arr = np.asarray(v, dtype=float).ravel()
                    index[path] = (_FLOAT, slice(len(floats), len(floats) + arr.size))
                    floats.extend(arr.tolist())
            else:
                index[path] = (_OTHER, len(others))
                others.append(v if f.count is None else tuple(np.asarray(v).tolist()))
    decoded = Decoded(stamp, np.array(floats, dtype=float), others, strings, index)
    return decoded, {p: v for p, v in strings.items() if p not in sequences}, sequences
