"""The materials bound to meshes (UsdShade, the `preview` purpose, GeomSubsets), read as Material data
once each (docs/DESIGN.md section 1): UsdPreviewSurface with constant or UsdUVTexture inputs,
displayColor where nothing is bound."""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom, UsdShade

from usdbtf.core.materials import Material, TextureInput
from usdbtf.errors import InputError
from usdbtf.usd.textures import input_source, uv_texture


class MaterialReader:
    """Materials in the order first met; `prims` holds each one's prim (None: displayColor)."""

    def __init__(self, time: Usd.TimeCode, warnings: list[str]):
        self.time = time
        self.warnings = warnings
        self.materials: list[Material] = []
        self.prims: list[Usd.Prim | None] = []
        self._index: dict[str, int] = {}

    def face_materials(self, mesh: UsdGeom.Mesh, n_faces: int, has_color: bool) -> np.ndarray:
        # usdbtf evaluates UsdPreviewSurface, so it asks for the `preview` binding, which
        # UsdShade falls back to the all-purpose binding for (as Hydra's preview renderer does).
        binding = UsdShade.MaterialBindingAPI(mesh.GetPrim())
        default = self.material_for(binding.ComputeBoundMaterial(UsdShade.Tokens.preview)[0], mesh)
        per_face = np.full(n_faces, default, np.int64)
        for subset in UsdShade.MaterialBindingAPI(mesh.GetPrim()).GetMaterialBindSubsets():
            faces = np.asarray(subset.GetIndicesAttr().Get(self.time) or [], np.int64)
            if len(faces) and (faces.min() < 0 or faces.max() >= n_faces):
                raise InputError(f"{subset.GetPrim().GetPath()}: GeomSubset indices out of range for {n_faces} faces")
            mat = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial(UsdShade.Tokens.preview)[0]
            if mat:
                per_face[faces] = self.material_for(mat, mesh)
        return per_face

    def material_for(self, material: UsdShade.Material, mesh: UsdGeom.Mesh) -> int:
        key = str(material.GetPath()) if material else "<displayColor>"
        if key in self._index:
            return self._index[key]
        if material:
            m = self._read_preview_surface(material)
        else:
            m = Material(name=key, lambertian=True)
        self._index[key] = len(self.materials)
        self.materials.append(m)
        self.prims.append(material.GetPrim() if material else None)
        return self._index[key]

    def _read_preview_surface(self, material: UsdShade.Material) -> Material:
        name = str(material.GetPath())
        shader = material.ComputeSurfaceSource()[0]
        if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
            self.warnings.append(f"{name}: surface is not a UsdPreviewSurface, shaded as 0.18 grey")
            return Material(name=name)
        values = {}
        for key, width in (
            ("diffuseColor", 3),
            ("specularColor", 3),
            ("metallic", 1),
            ("roughness", 1),
            ("opacity", 1),
        ):
            values[key] = self._input(shader, key, width)
            self._warn_out_of_range(shader, key, values[key])
        normal = self._input(shader, "normal", 3)
        use_spec = self._constant(shader, "useSpecularWorkflow")
        threshold = self._constant(shader, "opacityThreshold")
        return Material(
            name=name,
            diffuse=values["diffuseColor"],
            specular=values["specularColor"],
            metallic=values["metallic"],
            roughness=values["roughness"],
            opacity=values["opacity"],
            normal=normal if isinstance(normal, TextureInput) else None,  # a constant normal bends nothing
            use_specular_workflow=bool(use_spec is not None and use_spec[0]),
            opacity_threshold=float(threshold[0]) if threshold is not None else 0.0,
        )

    def _warn_out_of_range(self, shader: UsdShade.Shader, key: str, value) -> None:
        """Constant inputs outside 0..1 are clamped when shading (a colour only below 0: one over 1
        is the user's to choose); say so once, with the value."""
        if not isinstance(value, np.ndarray) or value.size == 0:
            return
        low, high = float(value.min()), float(value.max())
        top = None if key in ("diffuseColor", "specularColor") else 1.0
        if low < 0.0 or (top is not None and high > top):
            shown = low if low < 0.0 else high
            self.warnings.append(
                f"{shader.GetPath()}.inputs:{key} is {shown:g}, outside 0..1: shaded as {min(max(shown, 0.0), 1.0):g}"
            )

    def _value(self, shader: UsdShade.Shader, key: str, attr) -> np.ndarray | None:
        value = attr.Get(self.time)
        if value is None:
            return None
        value = np.atleast_1d(np.asarray(value, np.float32))
        if not np.all(np.isfinite(value)):
            raise InputError(f"{shader.GetPath()}.inputs:{key} is not finite")
        return value

    def _constant(self, shader: UsdShade.Shader, key: str) -> np.ndarray | None:
        inp = shader.GetInput(key)
        source = input_source(inp, self.warnings) if inp else None
        if source is None:
            return None
        if source[0] == "output":
            self.warnings.append(
                f"{shader.GetPath()}.{key}: connected to a node, which is not supported here; using its own value"
            )
            return self._value(shader, key, inp.GetAttr())
        return self._value(shader, key, source[1])

    def _input(self, shader: UsdShade.Shader, key: str, width: int):
        inp = shader.GetInput(key)
        source = input_source(inp, self.warnings) if inp else None
        if source is None:
            return None
        kind, what = source
        if kind == "output":
            node = UsdShade.Shader(what.GetPrim())
            if node and node.GetIdAttr().Get() == "UsdUVTexture":
                return uv_texture(node, str(what.GetBaseName()), key, self.time, self.warnings)
            self.warnings.append(f"{shader.GetPath()}.{key}: connected to an unsupported node, using its value")
            what = inp.GetAttr()
        return self._value(shader, key, what)
