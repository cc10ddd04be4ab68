"""MikkTSpace tangents (mikktspace.py, pure) and tangent-space B in those frames (bent.py)."""
