"""MikkTSpace tangents (mikktspace.py, pure) and tangent-space maps in those frames (maps.py)."""
