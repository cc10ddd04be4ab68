"""User tools. blender_view.py runs inside Blender (`blender --python scripts/tools/blender_view.py`)."""
