"""One PDO's frame packed and unpacked in a single struct call (no ROS), compiled from canopen's
own mapping of it (the one the bridge wrote by SDO, or the drive's pre-mapped one).

Why: canopen's per-variable accessors (``pdo_map["Target torque"].raw = v``) look the variable up
by name, handle any bit alignment and format log arguments on every access; at 400 Hz and 24 PDOs a
sample that was a third of the bridge's and the emulator's CPU. Our mappings are whole bytes, so a
``struct.Struct`` of the mapped objects' own types does the same job. The tests hold every codec
equal to canopen's accessors on the same mapping.
"""

from __future__ import annotations

import struct


class PdoCodecError(ValueError):
    """A mapping the codec cannot pack (not whole bytes), or a frame that does not fit it."""


class PdoCodec:
    """The mapped objects of one PDO, in frame order, by object index."""

    def __init__(self, pdo_map):
        self.name = pdo_map.name
        self.cob_id = pdo_map.cob_id
        fmt, end, indices = "<", 0, []
        for var in pdo_map.map:
            if not var.length:
                continue                       # an unused slot
            packer = var.od.STRUCT_TYPES.get(var.od.data_type)
            if var.offset % 8 or not isinstance(packer, struct.Struct) or var.length != 8 * packer.size:
                raise PdoCodecError(f"{self.name}: {var.name} (0x{var.index:04X}) is not mapped on whole bytes")
            start = var.offset // 8
            fmt += "x" * (start - end) + packer.format.lstrip("<")
            end = start + packer.size
            indices.append(var.index)
        self.indices = tuple(indices)
        self.struct = struct.Struct(fmt)

    def carries(self, *indices: int) -> bool:
        return all(i in self.indices for i in indices)

    def pack(self, values: dict) -> bytes:
        """The frame of ``values`` ({object index: raw value}; every mapped object must be there)."""
        try:
            return self.struct.pack(*[values[i] for i in self.indices])
        except (KeyError, struct.error) as exc:
            raise PdoCodecError(f"{self.name}: cannot pack {values}: {exc}") from exc

    def unpack(self, data) -> dict:
        """{object index: raw value} of a frame; PdoCodecError when it is not this PDO's length."""
        if len(data) != self.struct.size:
            raise PdoCodecError(f"{self.name}: {len(data)} bytes, the mapping has {self.struct.size}")
        return dict(zip(self.indices, self.struct.unpack(data)))
