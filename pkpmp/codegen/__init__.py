"""Generated C for the real-time loop (``pkpmp export c``, docs/codegen.md).

- :mod:`pkpmp.codegen.expressions` -- a robot's closed-form kinematics and one PMP step as CasADi expressions;
- :mod:`pkpmp.codegen.export` -- the C folder: CasADi-generated code, the loop with pkpmp's guard, header,
  example, Makefile;
- :mod:`pkpmp.codegen.compiled` -- a compiled export back in Python (ctypes): the C loop, the C kinematics as a
  body schema.
"""

from pkpmp.codegen.compiled import CompiledExport, CompiledKinematics, load_export
from pkpmp.codegen.export import CExport, build_export, export_c

__all__ = ["CExport", "CompiledExport", "CompiledKinematics", "build_export", "export_c", "load_export"]
