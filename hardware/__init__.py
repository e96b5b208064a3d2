"""Robot drivers (installed as ``eyerl.hardware``)."""
