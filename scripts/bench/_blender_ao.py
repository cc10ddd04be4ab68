"""Blender side of bench_blender.py: Cycles' AO bake of an OBJ's UV atlas.  [runs inside bpy]

    BPY_VENV/bin/python scripts/bench/_blender_ao.py MESH.obj OUT.npy RESOLUTION SAMPLES THREADS

Imports the OBJ without axis conversion, bakes type='AO' (cosine-weighted about the shading
normal; world AO distance 1e4, beyond the scene) with Cycles on the CPU, no adaptive sampling,
no denoising, no margin, into a float image, and saves its first channel as (R, R) float32 with
row 0 at the top (aobake's layout). Prints 'SECONDS <bake seconds>' (the bake call alone) and
'CPU_SECONDS <seconds>' (this process's CPU time over the same call, every thread).
"""

import sys
import time

import bpy
import numpy as np

mesh_path, out_path, resolution, samples, threads = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:6])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.obj_import(filepath=mesh_path, forward_axis="Y", up_axis="Z")
obj = bpy.context.selected_objects[0]
scene = bpy.context.scene
scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = samples
scene.cycles.use_adaptive_sampling = False
scene.cycles.use_denoising = False
scene.render.threads_mode = "FIXED"
scene.render.threads = threads
scene.world = bpy.data.worlds.new("world")
scene.world.light_settings.distance = 1e4
image = bpy.data.images.new("ao", resolution, resolution, float_buffer=True)
image.pixels.foreach_set(np.full(resolution * resolution * 4, -1.0, dtype=np.float32))  # -1: not baked
material = bpy.data.materials.new("bake")
material.use_nodes = True
node = material.node_tree.nodes.new("ShaderNodeTexImage")
node.image = image
material.node_tree.nodes.active = node
obj.data.materials.clear()
obj.data.materials.append(material)
bpy.context.view_layer.objects.active = obj
obj.select_set(True)
scene.render.bake.margin = 0
t0, c0 = time.perf_counter(), time.process_time()
bpy.ops.object.bake(type="AO")
seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
pixels = np.array(image.pixels[:], dtype=np.float32).reshape(resolution, resolution, 4)
np.save(out_path, pixels[::-1, :, 0])  # Blender stores the bottom row first
print(f"SECONDS {seconds}")
print(f"CPU_SECONDS {cpu_seconds}")
