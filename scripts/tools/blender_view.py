"""Show an aobake bake in Blender: import NAME.glb and wire its occlusion map into the material.

Blender's glTF importer puts the occlusionTexture only into a "glTF Material Output" group, which
Cycles and EEVEE never render: the bake is in the file but not on screen. This script multiplies
the material's Base Color by the occlusion map (the R channel of NAME_F.png, linear: read as
Non-Color), so the model shows its F under any lighting; with --flat it shows F itself, an
emission of gray F under the Standard view transform (what NAME_F.png holds, texel for texel).

    blender --python scripts/tools/blender_view.py -- out/spot.glb               # opens Blender, wired
    blender -b --python scripts/tools/blender_view.py -- out/spot.glb --save out/spot.blend
    python scripts/tools/blender_view.py out/spot.glb --render spot.png --flat    # with the bpy module

No dependency of aobake: run it with Blender's own Python or with `pip install bpy` in a separate
virtual environment (bpy pins its own Python version).
"""

from __future__ import annotations

import argparse
import math
import sys


def arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="blender_view.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("glb", help="NAME.glb written by aobake bake (F as its occlusionTexture)")
    parser.add_argument("--flat", action="store_true",
                        help="show F itself (emission, Standard view) instead of Base Color x F")
    parser.add_argument("--save", metavar="OUT.blend", help="save the wired scene")
    parser.add_argument("--render", metavar="OUT.png", help="render one picture with Cycles")
    parser.add_argument("--size", type=int, default=480, help="render size in pixels (default 480)")
    parser.add_argument("--samples", type=int, default=32, help="Cycles samples (default 32)")
    return parser.parse_args(argv)


def occlusion_socket(material):
    """The output socket feeding the 'Occlusion' input of the importer's glTF output group, or None."""
    for node in material.node_tree.nodes:
        if node.type == "GROUP" and node.node_tree is not None and "glTF" in node.node_tree.name:
            occlusion = node.inputs.get("Occlusion")
            if occlusion is not None and occlusion.is_linked:
                return occlusion.links[0].from_socket
    return None


def wire(material, flat: bool) -> bool:
    """Connect the occlusion map to what renders; False when the material has none."""
    socket = occlusion_socket(material)
    if socket is None:
        return False
    nodes, links = material.node_tree.nodes, material.node_tree.links
    output = next(n for n in nodes if n.type == "OUTPUT_MATERIAL")
    if flat:
        emission = nodes.new("ShaderNodeEmission")
        links.new(socket, emission.inputs["Color"])
        links.new(emission.outputs["Emission"], output.inputs["Surface"])
        return True
    bsdf = next((n for n in nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is None:
        return False
    base = bsdf.inputs["Base Color"]
    mix = nodes.new("ShaderNodeMix")
    mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
    mix.inputs["Factor"].default_value = 1.0
    color_a, color_b = (s for s in mix.inputs if s.type == "RGBA")
    if base.is_linked:
        links.new(base.links[0].from_socket, color_a)
    else:
        color_a.default_value = base.default_value
    links.new(socket, color_b)
    links.new(next(s for s in mix.outputs if s.type == "RGBA"), base)
    return True


def frame_camera(bpy, objects) -> None:
    """A camera looking at the imported meshes' bounding sphere from the front right, above."""
    from mathutils import Vector

    corners = [o.matrix_world @ Vector(c) for o in objects for c in o.bound_box]
    lo = Vector([min(c[i] for c in corners) for i in range(3)])
    hi = Vector([max(c[i] for c in corners) for i in range(3)])
    center, radius = (lo + hi) / 2, max((hi - lo).length / 2, 1e-6)
    cam_data = bpy.data.cameras.new("aobake view")
    cam_data.angle = math.radians(35)
    cam = bpy.data.objects.new("aobake view", cam_data)
    bpy.context.scene.collection.objects.link(cam)
    direction = Vector((0.6, 1.0, 0.45)).normalized()  # glTF's +z (a model's front) is Blender's -y
    cam.location = center + direction * radius * 1.1 / math.sin(cam_data.angle / 2)
    cam.rotation_euler = (-direction).to_track_quat("-Z", "Y").to_euler()
    cam_data.clip_end = 10 * radius + (cam.location - center).length
    bpy.context.scene.camera = cam


def white_sky(bpy):
    """A uniform white sky (a white diffuse surface under it shows about F), seen by the camera as
    mid gray so the model stands out."""
    world = bpy.data.worlds.new("aobake white sky")
    world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    light = nodes["Background"]
    light.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    seen = nodes.new("ShaderNodeBackground")
    seen.inputs["Color"].default_value = (0.32, 0.32, 0.32, 1.0)
    path, mix = nodes.new("ShaderNodeLightPath"), nodes.new("ShaderNodeMixShader")
    links.new(path.outputs["Is Camera Ray"], mix.inputs["Fac"])
    links.new(light.outputs["Background"], mix.inputs[1])
    links.new(seen.outputs["Background"], mix.inputs[2])
    links.new(mix.outputs["Shader"], nodes["World Output"].inputs["Surface"])
    return world


def main(argv: list[str]) -> int:
    args = arguments(argv)
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=args.glb)
    wired = sum(wire(m, args.flat) for m in bpy.data.materials if m.use_nodes)
    if not wired:
        print(f"{args.glb}: no material with an occlusion texture (a per-vertex bake? its F is COLOR_0)",
              file=sys.stderr)
        return 2
    scene = bpy.context.scene
    scene.world = white_sky(bpy)
    scene.view_settings.view_transform = "Standard"  # no filmic curve: gray value = the rendered value
    meshes = [o for o in scene.objects if o.type == "MESH"]
    frame_camera(bpy, meshes)
    print(f"wired the occlusion map of {wired} material(s) ({'F as emission' if args.flat else 'Base Color x F'})")
    if args.save:
        bpy.ops.wm.save_as_mainfile(filepath=args.save)
        print(args.save)
    if args.render:
        scene.render.engine = "CYCLES"
        scene.cycles.samples = args.samples
        scene.cycles.device = "CPU"
        scene.render.resolution_x = scene.render.resolution_y = args.size
        scene.render.filepath = args.render
        bpy.ops.render.render(write_still=True)
        print(args.render)
    return 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    code = main(argv)
    if code:
        sys.exit(code)
