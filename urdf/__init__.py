"""The bundled robot descriptions (URDF + pkpmp block), shipped inside the package as ``pkpmp.urdf``."""
