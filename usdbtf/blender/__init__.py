"""usdbtf for Blender (4.2 and later, and the `bpy` module): bake BTFs for a scene's materials as
Blender exports it to USD (docs/BLENDER.md).

- Material Properties > usdbtf: a material's meso-geometry tile (a USD file), the size of one
  repeat in scene units, and its bake settings, stored on the material.
- File > Export > USD with BTFs (`usdbtf.export_usd_btf`): Blender's own USD export, then
  `usdbtf assign` for every tagged material and `usdbtf bake` of the exported file, run with the
  usdbtf command of the add-on's preferences (an environment of its own: usdbtf's dependencies are
  not Blender's). It writes SCENE.usda and, beside it, SCENE_btf.usda with the BTFs. Progress shows
  in the status bar; a failure is reported in one line.
- Where Blender's Python has pxr (the full Blender application; not the bpy module), a USD export
  hook also writes each tagged material's bake settings during any USD export.
- Importing SCENE_btf.usda back (File > Import > USD) gives each BTF material its fallback: the
  UsdPreviewSurface with the relief maps the bake wrote.

Only bpy and the standard library are imported: this runs in Blender's Python.
"""

from __future__ import annotations

import json
import math
import os
import queue
import shlex
import subprocess
import threading

import bpy
from bpy.props import BoolProperty, FloatVectorProperty, IntProperty, IntVectorProperty, PointerProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from .bake_settings import MaterialBake, assign_command, author_bake_settings, bake_command, btf_output

bl_info = {  # Blender before 4.2 reads this; 4.2 and later read blender_manifest.toml
    "name": "usdbtf",
    "author": "usdbtf",
    "version": (0, 1, 0),
    "blender": (4, 2, 0),
    "location": "Material Properties > usdbtf; File > Export > USD with BTFs",
    "description": "Bake BTFs with silhouettes for meso-geometry tiles on USD export",
    "category": "Import-Export",
}

PACKAGE = __package__ or __name__


class UsdbtfPreferences(bpy.types.AddonPreferences):
    bl_idname = PACKAGE

    command: StringProperty(  # type: ignore[valid-type]
        name="usdbtf command",
        description="The usdbtf executable of the environment usdbtf is installed in (e.g. "
        "/path/to/venv/bin/usdbtf), or a command line such as '/path/to/python -m usdbtf'",
        default="usdbtf",
    )

    def draw(self, context):
        self.layout.prop(self, "command")


class UsdbtfMaterialSettings(bpy.types.PropertyGroup):
    enabled: BoolProperty(name="Bake a BTF", description="Replace this material by a BTF baked from a tile")  # type: ignore[valid-type]
    tile: StringProperty(name="Tile", subtype="FILE_PATH", description="USD stage of the meso-geometry tile")  # type: ignore[valid-type]
    tile_size: FloatVectorProperty(  # type: ignore[valid-type]
        name="Tile size", size=2, default=(0.1, 0.1), min=1e-6, description="One repeat of the tile, in scene units"
    )
    directions: IntVectorProperty(  # type: ignore[valid-type]
        name="Directions", size=2, default=(16, 32), min=1, description="The direction grid, theta x phi"
    )
    resolution: IntProperty(name="Texels", default=64, min=1, description="BTF texels across one tile")  # type: ignore[valid-type]
    spp: IntProperty(name="Samples", default=6, min=1, description="N x N jittered samples per texel")  # type: ignore[valid-type]
    bounces: IntProperty(name="Bounces", default=3, min=0, description="Interreflections (0: direct light only)")  # type: ignore[valid-type]


class USDBTF_PT_material(bpy.types.Panel):
    bl_label = "usdbtf"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "material"

    @classmethod
    def poll(cls, context):
        return context.material is not None

    def draw_header(self, context):
        self.layout.prop(context.material.usdbtf, "enabled", text="")

    def draw(self, context):
        settings = context.material.usdbtf
        layout = self.layout
        layout.active = settings.enabled
        layout.prop(settings, "tile")
        layout.prop(settings, "tile_size")
        layout.prop(settings, "directions")
        layout.prop(settings, "resolution")
        layout.prop(settings, "spp")
        layout.prop(settings, "bounces")


def uv_density(material: bpy.types.Material) -> float | None:
    """st units per scene unit on the meshes that use `material`: sqrt(UV area / world area) of their
    faces with it (None when no face has UVs). The tile size is given in scene units; USD wants it
    in st units (docs/DESIGN.md section 7)."""
    uv_area = world_area = 0.0
    for ob in bpy.data.objects:
        if ob.type != "MESH" or material.name not in [s.material.name for s in ob.material_slots if s.material]:
            continue
        mesh = ob.data
        layer = mesh.uv_layers.active
        if layer is None:
            continue
        slots = {i for i, s in enumerate(ob.material_slots) if s.material == material}
        mesh.calc_loop_triangles()
        m = ob.matrix_world
        for tri in mesh.loop_triangles:
            if tri.material_index not in slots:
                continue
            p = [m @ mesh.vertices[v].co for v in tri.vertices]
            world_area += (p[1] - p[0]).cross(p[2] - p[0]).length / 2.0
            a, b, c = (layer.data[k].uv for k in tri.loops)
            uv_area += abs((b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])) / 2.0
    if world_area <= 0.0 or uv_area <= 0.0:
        return None
    return math.sqrt(uv_area / world_area)


def tagged_materials() -> list[MaterialBake]:
    """Every material with "Bake a BTF" on and a tile (its path made absolute)."""
    bakes = []
    for mat in bpy.data.materials:
        s = mat.usdbtf
        if not s.enabled or not s.tile:
            continue
        density = uv_density(mat) or 1.0  # without UVs the renderer's charts are in scene units
        bakes.append(
            MaterialBake(
                name=mat.name,
                tile=bpy.path.abspath(s.tile),
                tile_size_st=(s.tile_size[0] * density, s.tile_size[1] * density),
                directions=(s.directions[0], s.directions[1]),
                resolution=s.resolution,
                spp=s.spp,
                bounces=s.bounces,
            )
        )
    return bakes


def _command(context) -> list[str]:
    prefs = context.preferences.addons.get(PACKAGE)
    return shlex.split(prefs.preferences.command if prefs else "usdbtf")


class _Job:
    """The usdbtf commands of one export, run one after another in a thread; their progress lines
    (USDBTF_PROGRESS=lines) and the last error line come back through a queue."""

    def __init__(self, commands: list[list[str]]):
        self.commands = commands
        self.messages: queue.Queue = queue.Queue()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        env = {**os.environ, "USDBTF_PROGRESS": "lines"}
        for k, argv in enumerate(self.commands):
            try:
                proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
            except OSError as exc:
                self.messages.put(("error", f"cannot run {argv[0]} ({exc}): set the usdbtf command in the preferences"))
                return
            last = ""
            for line in proc.stderr:
                line = line.strip()
                try:
                    p = json.loads(line) if line.startswith("{") else None
                except ValueError:
                    p = None
                if isinstance(p, dict) and "stage" in p:
                    self.messages.put(("progress", (k, p["stage"], p["done"], max(p["total"], 1))))
                elif line:
                    last = line
            out = proc.stdout.read().strip()
            if proc.wait() != 0:
                self.messages.put(("error", last.removeprefix("usdbtf: error: ") or f"{argv[1]} failed"))
                return
            self.messages.put(("done", (k, out.splitlines()[-1] if out else "")))
        self.messages.put(("finished", None))


class USDBTF_OT_export(bpy.types.Operator, ExportHelper):
    """Export the scene to USD and bake a BTF for every material tagged in its usdbtf panel"""

    bl_idname = "usdbtf.export_usd_btf"
    bl_label = "Export USD with BTFs"
    filename_ext = ".usda"
    filter_glob: StringProperty(default="*.usd;*.usda;*.usdc", options={"HIDDEN"})  # type: ignore[valid-type]

    def _start(self, context) -> list[list[str]] | None:
        bakes = tagged_materials()
        if not bakes:
            self.report({"ERROR"}, "no material has 'Bake a BTF' on with a tile (Material Properties > usdbtf)")
            return None
        missing = [b.tile for b in bakes if not os.path.isfile(b.tile)]
        if missing:
            self.report({"ERROR"}, f"no such tile: {missing[0]}")
            return None
        result = bpy.ops.wm.usd_export(filepath=self.filepath, export_materials=True, export_uvmaps=True)
        if "FINISHED" not in result:
            self.report({"ERROR"}, f"Blender's USD export of {self.filepath} failed")
            return None
        usdbtf = _command(context)
        commands = [assign_command(usdbtf, self.filepath, b) for b in bakes]
        return commands + [bake_command(usdbtf, self.filepath, btf_output(self.filepath))]

    def execute(self, context):
        commands = self._start(context)
        if commands is None:
            return {"CANCELLED"}
        self.job = _Job(commands)
        self.job.thread.start()
        if bpy.app.background:  # no event loop to poll from: wait here
            self.job.thread.join()
            return self._drain(context)
        context.window_manager.progress_begin(0, 100)
        self.timer = context.window_manager.event_timer_add(0.25, window=context.window)
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        state = self._drain(context)
        if state == {"RUNNING_MODAL"}:
            return state
        context.window_manager.event_timer_remove(self.timer)
        context.window_manager.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        return state

    def _drain(self, context):
        """Show what the job reported since the last call; {'FINISHED'}, {'CANCELLED'} or {'RUNNING_MODAL'}."""
        while True:
            try:
                kind, value = self.job.messages.get_nowait()
            except queue.Empty:
                return {"RUNNING_MODAL"}
            if kind == "error":
                self.report({"ERROR"}, f"usdbtf: {value}")
                return {"CANCELLED"}
            if kind == "finished":
                self.report({"INFO"}, f"usdbtf: wrote {btf_output(self.filepath)}")
                return {"FINISHED"}
            if kind == "progress" and not bpy.app.background:
                step, stage, done, total = value
                share = (step + done / total) / len(self.job.commands)
                context.window_manager.progress_update(100.0 * share)
                if context.workspace is not None:
                    context.workspace.status_text_set(f"usdbtf: {stage} {done}/{total}")


def _menu_export(self, context):
    self.layout.operator(USDBTF_OT_export.bl_idname, text="USD with BTFs (.usda)")


CLASSES = (UsdbtfPreferences, UsdbtfMaterialSettings, USDBTF_PT_material, USDBTF_OT_export)
_hook_classes: list = []


def _register_export_hook() -> None:
    """Where Blender's Python has pxr, a USDHook writes the bake settings during every USD export."""
    try:
        import pxr  # noqa: F401
    except ImportError:
        return  # the bpy module: a registered hook would abort when called; the operator does the work
    if not hasattr(bpy.types, "USDHook"):
        return

    class UsdbtfExportHook(bpy.types.USDHook):
        bl_idname = "usdbtf_bake_settings"
        bl_label = "usdbtf: BTF bake settings"
        bl_description = "Write each usdbtf-tagged material's bake settings (run usdbtf bake on the file)"

        @staticmethod
        def on_export(export_context):
            stage = export_context.get_stage()
            folder = os.path.dirname(stage.GetRootLayer().realPath or "")
            author_bake_settings(stage, tagged_materials(), folder)
            return True

    bpy.utils.register_class(UsdbtfExportHook)
    _hook_classes.append(UsdbtfExportHook)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Material.usdbtf = PointerProperty(type=UsdbtfMaterialSettings)
    bpy.types.TOPBAR_MT_file_export.append(_menu_export)
    _register_export_hook()


def unregister():
    bpy.types.TOPBAR_MT_file_export.remove(_menu_export)
    for cls in reversed(_hook_classes):
        bpy.utils.unregister_class(cls)
    _hook_classes.clear()
    del bpy.types.Material.usdbtf
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
