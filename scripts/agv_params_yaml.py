"""Write config/<node>.yaml from a node's PARAMS spec (one-off helper)."""
import importlib
import sys
from pathlib import Path
mod, out = sys.argv[1], sys.argv[2]
PARAMS = importlib.import_module(mod).PARAMS
lines = ["/**:", "  ros__parameters:"]
for s in PARAMS:
    v = s.default
    if isinstance(v, bool): txt = "true" if v else "false"
    elif isinstance(v, str): txt = f'"{v}"'
    elif isinstance(v, float): txt = repr(v) if "e" not in repr(v) or "." in repr(v) else repr(v).replace("e", ".0e")
    elif isinstance(v, list) and all(isinstance(x, str) for x in v): txt = "[" + ", ".join(f'"{x}"' for x in v) + "]"
    elif isinstance(v, list): txt = "[" + ", ".join(repr(float(x)) for x in v) + "]"
    else: txt = str(v)
    unit = f" [{s.unit}]" if s.unit else ""
    lines.append(f"    {s.name}: {txt}".ljust(40) + f"# {s.description}{unit}")
Path(out).write_text("\n".join(lines) + "\n")
