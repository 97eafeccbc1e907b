"""Read the port names a docstring's ``.. pydrake_system::`` block documents (shared by the rope
and water station tests, which check the documented ports against the built systems)."""

from __future__ import annotations

import re


def documented_ports(doc: str) -> dict:
    """{"input_ports": [...], "output_ports": [...]} of ``doc``'s pydrake_system block."""
    block = doc[doc.index(".. pydrake_system::"):]
    ports = {}
    for kind in ("input_ports", "output_ports"):
        names = []
        for line in block.split(f"{kind}:", 1)[1].splitlines()[1:]:
            m = re.match(r"\s*- (\w+)", line)
            if not m:
                break
            names.append(m.group(1))
        ports[kind] = names
    return ports
