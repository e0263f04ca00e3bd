"""usdbtf's UsdValidation validators, declared in schemas/plugInfo.json (generated from VALIDATORS)
and implemented here; `usdbtf validate` runs them with every validator USD has."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pxr import Tf, Usd, UsdValidation

from usdbtf.errors import UsdbtfError
from usdbtf.formats.compressed import basis_widths
from usdbtf.usd.schema import BAKE_API, PLUGIN_NAME, SURFACE_API, has_applied_schema


@dataclass(frozen=True)
class ValidatorInfo:
    doc: str
    schema_types: tuple[str, ...]


VALIDATORS = {
    "BtfTexturesValidator": ValidatorInfo(
        "A baked BTF's textures exist and read, and agree with its directions, resolution and the "
        "components per factor slot (its ranks): coefficient channels, basis sizes, VMF atlas.",
        ("UsdBtfSurfaceAPI",),
    ),
    "BtfBakeSettingsValidator": ValidatorInfo(
        "A material's bake settings are in range and its meso-geometry tile stage opens and holds "
        "a bakeable tile (meshes, finite points, valid indices).",
        ("UsdBtfBakeSettingsAPI",),
    ),
}


def _error(prim: Usd.Prim, name: str, message: str) -> UsdValidation.ValidationError:
    site = UsdValidation.ValidationErrorSite(prim.GetStage(), prim.GetPath())
    return UsdValidation.ValidationError(name, UsdValidation.ValidationErrorType.Error, [site], message)


def texture_problems(prim: Usd.Prim) -> list[tuple[str, str]]:
    """(error name, message) for each problem of the BTF on prim (a BtfSurfaceAPI shader)."""
    from usdbtf.core.light_cells import cell_count
    from usdbtf.formats.textures import atlas_pages, image_shape, vmf_atlas_shape  # image I/O only when validating
    from usdbtf.usd.bake_layer import read_btf_prim

    layer = prim.GetStage().GetRootLayer().realPath or "stage"
    try:
        rec = read_btf_prim(prim, layer)
    except UsdbtfError as exc:
        return [("NotABtf", str(exc))]
    problems: list[tuple[str, str]] = []
    shapes = {}
    tex = rec.textures
    files = {"btf:vmf": rec.vmf, "btf:albedo": rec.albedo, "btf:lightImportance": rec.light_importance}
    files.update({f"btf:fallback:{key}": f for key, f in rec.fallback.items()})
    if tex is not None:
        files.update({"btf:viewBasis": tex.view_basis, "btf:lightBasis": tex.light_basis})
        files.update({f"btf:viewCoefficients[{k}]": f for k, f in enumerate(tex.view_coeffs)})
        files.update({f"btf:lightCoefficients[{k}]": f for k, f in enumerate(tex.light_coeffs)})
        files.update({f"btf:viewExponents[{k}]": f for k, f in enumerate(tex.view_exponents)})
        files.update({f"btf:lightExponents[{k}]": f for k, f in enumerate(tex.light_exponents)})
    for attr, path in files.items():
        if not path:
            continue
        if not Path(path).is_file():
            problems.append(("MissingTexture", f"{prim.GetPath()}.{attr}: texture {path} does not exist"))
            continue
        try:
            shapes[attr] = image_shape(Path(path))
        except UsdbtfError as exc:
            problems.append(("UnreadableTexture", f"{prim.GetPath()}.{attr}: {exc}"))
    w, h = rec.resolution
    d = len(rec.directions)
    atlases = rec.format_version >= 3  # coefficient textures are atlases of (H, W) cells
    for attr in ("btf:albedo",) + tuple(a for a in shapes if "Coefficients" in a or "Exponents" in a):
        if attr not in shapes:
            continue
        rows, cols = shapes[attr][:2]
        cells = atlases and attr != "btf:albedo"
        if (rows % h or cols % w) if cells else (rows, cols) != (h, w):
            problems.append(
                (
                    "BadTextureShape",
                    f"{prim.GetPath()}.{attr} is {cols}x{rows}, but btf:resolution is "
                    f"{w}x{h}" + (" (an atlas of such cells)" if cells else ""),
                )
            )
    if "btf:vmf" in shapes:
        want = vmf_atlas_shape(d, (h, w), rec.vmf_columns)
        if shapes["btf:vmf"][:2] != want:
            problems.append(
                (
                    "BadTextureShape",
                    f"{prim.GetPath()}.btf:vmf atlas is {shapes['btf:vmf'][1]}x"
                    f"{shapes['btf:vmf'][0]}, expected {want[1]}x{want[0]}",
                )
            )
    if "btf:lightImportance" in shapes:
        cells = cell_count(rec.direction_grid) if rec.direction_grid else 0
        if shapes["btf:lightImportance"][:2] != (h * cells, w * cells):
            problems.append(
                (
                    "BadTextureShape",
                    f"{prim.GetPath()}.btf:lightImportance is {shapes['btf:lightImportance'][1]}x"
                    f"{shapes['btf:lightImportance'][0]}, expected {w * cells}x{h * cells}"
                    + ("" if cells else " (it needs a btf:directionGrid)"),
                )
            )
    if tex is not None:
        for side in ("view", "light"):
            counts = getattr(tex, f"{side}_components")
            integers = bool(getattr(tex, f"{side}_exponents"))  # integer textures: 4 channels a file
            for kind, listed, needed in (
                ("Coefficients", getattr(tex, f"{side}_coeffs"), sum(counts)),
                ("Exponents", getattr(tex, f"{side}_exponents"), len(counts) if integers else 0),
            ):
                found = [a for a in shapes if a.startswith(f"btf:{side}{kind}")]
                if len(found) != len(listed):
                    continue  # missing or unreadable: reported above
                if atlases:  # the writer's layout is fixed by the channel count
                    want = [(rows * h, cols * w, 4) for _, rows, cols in atlas_pages(needed, (h, w))] if needed else []
                    got = [shapes[a] for a in found]
                    if got != want:
                        problems.append(
                            (
                                "RanksInconsistent",
                                f"{prim.GetPath()}: btf:{side}Components need {needed} "
                                f"{side} {kind.lower()[:-1]} channels in atlases of shapes {want}, but its "
                                f"textures are {got}",
                            )
                        )
                    continue
                channels = sum(shapes[a][2] for a in found)
                want = 4 * -(-needed // 4) if integers else needed
                if channels != want:
                    problems.append(
                        (
                            "RanksInconsistent",
                            f"{prim.GetPath()}: btf:{side}Components need {want} "
                            f"{side} {kind.lower()[:-1]} channels, but its textures hold {channels}",
                        )
                    )
            basis = f"btf:{side}Basis"
            widths = basis_widths(tex.view_components, tex.light_components, tex.encoding)
            want = (widths[side == "light"], d, 1 if side == "view" else 3)
            if basis in shapes and shapes[basis] != want:
                problems.append(
                    (
                        "RanksInconsistent",
                        f"{prim.GetPath()}.{basis} is {shapes[basis][1]}x"
                        f"{shapes[basis][0]} with {shapes[basis][2]} channels, expected {want[1]}x{want[0]} "
                        f"with {want[2]} for {d} directions and btf:{side}Components {list(counts)}",
                    )
                )
    return problems


def settings_problems(prim: Usd.Prim) -> list[tuple[str, str]]:
    """(error name, message) for each problem of a material's bake settings and tile."""
    from usdbtf.core.settings import settings_for
    from usdbtf.usd.scene_form import read_assignment

    try:
        assignment = read_assignment(prim)
    except UsdbtfError as exc:
        return [("MissingTile", f"{prim.GetPath()}: {exc}")]
    problems = []
    try:
        settings_for(assignment.authored)
    except UsdbtfError as exc:
        problems.append(("BadBakeSettings", f"{prim.GetPath()}: {exc}"))
    try:
        assignment.check_tile()
    except UsdbtfError as exc:
        problems.append(("BadMesoGeometry", f"{prim.GetPath()}: tile {assignment.tile}: {exc}"))
    return problems


def _prim_validator(problems, schema: str):
    def validate(prim, time_range=None):
        if not has_applied_schema(prim, schema):  # when registered without schema types, below
            return []
        return [_error(prim, name, message) for name, message in problems(prim)]

    return validate


def register_validators() -> None:
    """Register the implementations of plugInfo's validators. When USD built its validation
    registry before usdbtf registered its plugin, plugInfo's metadata is missing: the same
    validators are then registered with their metadata given here, for every prim (they check
    the applied schema themselves)."""
    registry = UsdValidation.ValidationRegistry()
    for name, problems, schema in (
        ("BtfTexturesValidator", texture_problems, SURFACE_API),
        ("BtfBakeSettingsValidator", settings_problems, BAKE_API),
    ):
        full = f"{PLUGIN_NAME}:{name}"
        if registry.HasValidator(full):
            continue
        validate = _prim_validator(problems, schema)
        try:
            registry.RegisterPluginPrimValidator(full, validate)
        except Tf.ErrorException:
            metadata = UsdValidation.ValidatorMetadata(
                name=full, doc=VALIDATORS[name].doc, keywords=[PLUGIN_NAME], schemaTypes=[], isSuite=False
            )
            registry.RegisterPrimValidator(metadata, validate)


__all__ = ["VALIDATORS", "register_validators", "texture_problems", "settings_problems"]
