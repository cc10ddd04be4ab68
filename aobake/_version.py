"""aobake: offline ambient-occlusion baker (accessibility F and bent normal B)."""

__version__ = "0.1.0"
