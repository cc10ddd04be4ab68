"""What occludes a bake and what cannot be occluded: occluder-only meshes, the ground plane and
culling (occluders, proximity), ray-origin clearance against nearby geometry, unoccludable parts."""
