"""NAME_keyframes.json: a keyframe bake's maps and the shared meshes written, and read back for interpolation."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import AobakeError, InputError
from ..exchange.bakedir import (
    BT_CHANNELS,
    WrittenBake,
    check_inputs_kept,
    write_maps,
    write_meshes,
    write_tangent_maps,
)
from ..exchange.bakeread import read_maps
from ..exchange.folder import output_folder, prepare_outdir
from ..exchange.gltfwrite import write_asset_glb
from ..exchange.images import file_bytes, read_image
from ..exchange.manifest import atlas_summary, manifest_header, read_manifest
from ..maps import Maps
from ..mesh import Mesh
from ..paths import check_name, check_regular, inside
from .keyframes import interpolate_maps, map_stats, posed_mesh, rest_layout, segment, slerp_unit
from .sources import open_source

log = logging.getLogger("aobake")


def write_keyframe_bake(outdir: str, anim) -> WrittenBake:
    """Write an anim.bake.AnimBake as an output folder; returns what it wrote.

    All or nothing (exchange.folder): every file staged and checked, NAME_keyframes.json (with
    the checksums of the others) last.
    """
    prepare_outdir(outdir)  # an unusable folder is reported before an input it would replace
    check_inputs_kept(outdir, anim.name, anim.source.inputs)
    with output_folder(outdir) as out:
        files, manifest = write_keyframes(out.stage, anim)
        manifest["seconds"] = {k: round(v, 4) for k, v in anim.seconds.items()}
        out.write_manifest(os.path.basename(files["manifest"]), manifest)
    return WrittenBake(anim, out.final(files), manifest)


def write_keyframes(outdir: str, anim) -> tuple[dict, dict]:
    """Write every keyframe's maps (and tangent-space B with --bent-space tangent/both) and the
    shared meshes (NAME.glb with the rest pose's TANGENT) into `outdir`; return (files, manifest
    dict, without its seconds and checksums)."""
    name, settings, layout, atlas, keys, segments = (anim.name, anim.settings, anim.layout, anim.atlas,
                                                     anim.keyframes, anim.segments)
    files = {}
    entries = []
    index_of = {k.time: i for i, k in enumerate(keys)}
    for i, key in enumerate(keys):
        kf = write_maps(outdir, name, key.maps, prefix=f"k{i:03d}_", b_png=settings.bent_space != "tangent")
        if settings.bent_space != "object":
            kf.update(write_tangent_maps(outdir, name, key.Bt, settings.normal_convention, prefix=f"k{i:03d}_"))
        files.update({f"k{i:03d}_{k}": v for k, v in kf.items()})
        entries.append({"index": i, "time": key.time, "files": {k: os.path.basename(v) for k, v in kf.items()},
                        "reused_from": index_of.get(key.reused_from) if key.reused_from is not None else None,
                        "reused_from_time": key.reused_from, "inserted": key.inserted,
                        "seconds": round(key.seconds, 4), "rays": key.rays, "stats": map_stats(key.maps)})
        if key.scene is not None:
            entries[-1]["scene"] = key.scene
    flat = anim.flat
    files.update(write_meshes(outdir, name, layout.mesh, atlas, files["k000_F_png"], keys[0].maps.F, anim.tangents,
                              glb=flat is None))
    asset_report = None
    if flat is not None:  # the animated asset itself, its skins, animations and morph targets kept
        files["glb"] = os.path.join(outdir, f"{name}.glb")
        asset_report = write_asset_glb(files["glb"], flat, atlas.uv, atlas.faces, atlas.source != "mesh",
                        file_bytes(files["k000_F_png"]), tangents=settings.bent_space != "object", name=name)
    files["manifest"] = os.path.join(outdir, f"{name}_keyframes.json")
    # a keyframe may reuse a keyframe or a checked mid-point that stayed a mid-point
    reused = [{"keyframe": e["index"], "time": e["time"], "reuses_keyframe": e["reused_from"],
               "reuses_time": e["reused_from_time"]} for e in entries if e["reused_from_time"] is not None]
    worst = {m: max((s[m] for s in segments), default=None) for m in ("F_mae", "F_p99", "B_median_deg")}
    manifest = {
        **manifest_header(anim.source.inputs, settings),
        "source": anim.source.describe(),
        "name": name,
        "start": anim.period[0], "end": anim.period[1], "loop": bool(anim.loop),
        "atlas": atlas_summary(atlas),
        "counts": {"triangles": int(len(layout.mesh.faces)), "points": int(len(anim.texels)),
                   "keyframes": len(keys), "poses_baked": anim.poses_baked, "rays": anim.rays},
        "times": [k.time for k in keys],
        "keyframes": entries,
        "reused": reused,
        "pose_tolerance": anim.pose_tolerance,
        "error": dict(anim.options, segments=segments, worst=worst) if anim.options["check_error"] else None,
        "files": {k: os.path.basename(v) for k, v in files.items() if not k.startswith("k")},
    }
    if asset_report is not None:  # the set baked (texCoord) and what NAME.glb added, as bake's manifest says
        manifest["gltf_asset"] = asset_report
    return files, manifest


@dataclass
class KeyframeSet:
    """A NAME_keyframes.json and its keyframes' maps, read on demand."""

    path: str
    manifest: dict
    times: np.ndarray
    _maps: dict = field(default_factory=dict)
    _tangents: dict = field(default_factory=dict)

    @property
    def loop(self) -> bool:
        return bool(self.manifest.get("loop", False))

    @property
    def period(self) -> tuple[float, float]:
        return float(self.manifest["start"]), float(self.manifest["end"])

    def maps(self, i: int) -> Maps:
        if i not in self._maps:
            if len(self._maps) >= 4:  # sequences walk forward: a few recent keyframes suffice
                self._maps.pop(next(iter(self._maps)))
            entry = self.manifest["keyframes"][i]["files"]
            folder = os.path.dirname(self.path)
            what = f"{self.path}: keyframe file"
            self._maps[i] = read_maps(inside(folder, entry["ao_exr"], what), inside(folder, entry["stderr_exr"], what))
        return self._maps[i]

    def at(self, t: float, loop: bool | None = None) -> Maps:
        """Maps interpolated at time t (loop: None = as baked)."""
        loop = self.loop if loop is None else loop
        i, j, a = segment(self.times, t, loop, self.period)
        return self.maps(i) if i == j else interpolate_maps(self.maps(i), self.maps(j), a)

    @property
    def has_tangent(self) -> bool:
        """Whether the keyframes hold tangent-space B (baked with --bent-space tangent or both)."""
        return all("Bt_exr" in k["files"] for k in self.manifest["keyframes"])

    def tangent(self, i: int) -> np.ndarray:
        """(R, R, 3) keyframe i's NAME_kNNN_Bt.exr as stored (in the bake's normal convention)."""
        if i not in self._tangents:
            if len(self._tangents) >= 4:
                self._tangents.pop(next(iter(self._tangents)))
            folder = os.path.dirname(self.path)
            path = inside(folder, self.manifest["keyframes"][i]["files"]["Bt_exr"], f"{self.path}: keyframe file")
            bt, names = read_image(path)
            if tuple(names[:3]) != BT_CHANNELS or bt.shape[:2] != self.maps(i).F.shape:
                raise InputError(f"{path}: not this keyframe's tangent-space B (channels {', '.join(names)})")
            self._tangents[i] = bt[..., :3]
        return self._tangents[i]

    def tangent_at(self, t: float, loop: bool | None = None) -> np.ndarray:
        """(R, R, 3) tangent-space B at time t along the great circle between the neighbouring
        keyframes' (each in its own pose's MikkTSpace frame, as the frames turn with the pose; a
        green flip of the DirectX convention commutes with the interpolation)."""
        loop = self.loop if loop is None else loop
        i, j, a = segment(self.times, t, loop, self.period)
        if i == j or a == 0:
            return self.tangent(i)
        if a == 1:
            return self.tangent(j)
        return slerp_unit(self.tangent(i), self.tangent(j), a).astype(np.float32)


def read_keyframes(path: str) -> KeyframeSet:
    """A NAME_keyframes.json, checked before anything is interpolated or written: its `name` is a
    plain file-name prefix, every keyframe's files are names inside the manifest's folder and
    exist as regular files, times are finite and increasing, the period finite."""
    path = check_regular(path)
    folder = os.path.dirname(path)
    try:
        manifest = read_manifest(path)
        if not isinstance(manifest, dict) or not isinstance(manifest.get("keyframes"), list):
            raise TypeError("no list of keyframes")
        times = np.array([float(k["time"]) for k in manifest["keyframes"]], dtype=np.float64)
        for k in manifest["keyframes"]:
            for key in ("ao_exr", "stderr_exr"):
                check_regular(inside(folder, k["files"][key], f"{path}: keyframe file"),
                              f" (listed by {path})")
        start, end = float(manifest["start"]), float(manifest["end"])
    except (ValueError, KeyError, TypeError, AttributeError, RecursionError) as exc:
        raise InputError(f"{path}: not a keyframes manifest ({type(exc).__name__}: {exc})") from None
    if "name" in manifest:
        check_name(manifest["name"], f"{path}: name")
    if not len(times) or not np.isfinite(times).all() or not np.all(np.diff(times) > 0):
        raise InputError(f"{path}: keyframe times must be present, finite and increasing")
    if not (np.isfinite(start) and np.isfinite(end) and start <= end):
        raise InputError(f"{path}: start {start!r} and end {end!r} must be finite, start <= end")
    return KeyframeSet(path, manifest, times)


def keyframe_poser(manifest_path: str, obj_mesh: Mesh):
    """A callable t -> (positions, normals) of the bake's NAME.obj vertices at the pose of time t,
    from the animation the keyframes manifest names, or None (logged) when that source is gone or
    is not the mesh the OBJ holds.

    NAME.obj is the rest layout's faces in order, its vertices split by the atlas; corner k of face
    i is rest-layout corner k of face i, which maps every OBJ vertex to the vertex it was cut from.
    """
    try:
        manifest = read_manifest(manifest_path)
        inputs = [i["path"] for i in manifest["inputs"]]
        kind = manifest["source"]["kind"]
        source = open_source(inputs, manifest["source"].get("animation") if kind == "gltf" else None,
                             None if kind == "gltf" else manifest["times"])
        layout = rest_layout(source.rest())
    except (AobakeError, OSError, ValueError, KeyError, TypeError) as exc:
        log.warning("preview: keyframes shown on the rest pose: cannot reopen the animation (%s)", exc)
        return None
    if layout.mesh.faces.shape != obj_mesh.faces.shape:
        log.warning("preview: keyframes shown on the rest pose: %s no longer matches the bake", inputs[0])
        return None
    index = np.zeros(len(obj_mesh.vertices), dtype=np.int64)
    index[obj_mesh.faces.ravel()] = layout.mesh.faces.ravel()
    gap = np.linalg.norm(layout.mesh.vertices[index] - obj_mesh.vertices, axis=1).max()
    if not gap <= 1e-6 * max(layout.mesh.radius, 1e-300):
        log.warning("preview: keyframes shown on the rest pose: %s no longer matches the bake", inputs[0])
        return None

    key_times = np.asarray(manifest["times"], dtype=np.float64)

    def at(t: float):
        mesh = posed_mesh(layout, source.pose(t))
        return mesh.vertices[index], mesh.normals[index]

    def pose(t: float):
        if kind == "gltf" or t in key_times:
            return at(t)
        # pose files hold poses at the keyframes only: between them, blend the two neighbours
        # linearly, as `interpolate` blends their maps
        j = int(np.clip(np.searchsorted(key_times, t), 1, len(key_times) - 1))
        t0, t1 = key_times[j - 1], key_times[j]
        a = float(np.clip((t - t0) / (t1 - t0), 0.0, 1.0)) if t1 > t0 else 0.0
        (v0, n0), (v1, n1) = at(float(t0)), at(float(t1))
        n = (1 - a) * n0 + a * n1
        return (1 - a) * v0 + a * v1, n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    return pose
