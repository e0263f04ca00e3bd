"""`usdbtf validate` and `usdbtf package`: UsdValidation over a stage, and usdz packaging."""

from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from pxr import Sdf, Sdr, Tf, UsdShade, UsdUtils, UsdValidation

from usdbtf.errors import InputError, UsageError
from usdbtf.usd.diagnostics import tf_message, usd_diagnostics
from usdbtf.usd.stage import open_stage


@dataclass(frozen=True)
class Finding:
    severity: str  # Error, Warn or Info
    identifier: str  # validator.errorName
    message: str
    sites: tuple[str, ...]  # prim or property paths, or layer identifiers

    def line(self) -> str:
        where = f" (at {', '.join(self.sites)})" if self.sites else ""
        return f"{self.severity}: {self.identifier}: {self.message}{where}"


def _site(site) -> str:
    if site.IsPrim() or site.IsProperty():
        return str(site.GetPrim().GetPath() if site.IsPrim() else site.GetProperty().GetPath())
    layer = site.GetLayer()
    return layer.identifier if layer else ""


def validate(path: str) -> list[Finding]:
    """Every validator USD knows (its own and usdbtf's, registered through plugInfo) over the stage."""
    with usd_diagnostics():
        stage = open_stage(path)
        registry = UsdValidation.ValidationRegistry()
        context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
        errors = context.Validate(stage)
    severity = {UsdValidation.ValidationErrorType.Error: "Error", UsdValidation.ValidationErrorType.Warn: "Warning"}
    findings = [
        Finding(
            severity.get(e.GetType(), "Info"),
            e.GetIdentifier(),
            " ".join(e.GetMessage().split()),
            tuple(s for s in map(_site, e.GetSites()) if s),
        )
        for e in errors
    ]
    if not _usd_knows_materialx():
        findings = [f for f in findings if not _unregistered_materialx_node(f)] + _materialx_findings(stage)
    return sorted(findings, key=lambda f: (f.severity != "Error", f.identifier, f.sites, f.message))


def _usd_knows_materialx() -> bool:
    """Whether this USD has the usdMtlx plugin (usd-core's wheels do not), so that Sdr knows the
    MaterialX nodes a BTF material's mtlx network uses."""
    return Sdr.Registry().GetShaderNodeByIdentifier("ND_standard_surface_surfaceshader") is not None


def _unregistered_materialx_node(finding: Finding) -> bool:
    return finding.identifier.endswith("MissingShaderIdInRegistry") and "shaderId 'ND_" in finding.message


def _materialx_findings(stage) -> list[Finding]:
    """Without usdMtlx, MaterialX's own validation checks each BTF material's mtlx network in its
    place (usdbtf.usd.materialx); without the materialx package either, a warning says it was not checked."""
    from usdbtf.usd.bake_layer import btf_materials
    from usdbtf.usd.materialx import NODE_PREFIX, validate_materialx

    findings = []
    for prim in btf_materials(stage):
        if not any(c.GetName().startswith(NODE_PREFIX) for c in prim.GetChildren()):
            continue
        site = (str(prim.GetPath()),)
        try:
            valid, message = validate_materialx(UsdShade.Material(prim))
        except InputError as exc:
            findings.append(Finding("Warning", "usdbtf:MaterialXNotChecked", str(exc), site))
            continue
        if not valid:
            findings.append(Finding("Error", "usdbtf:MaterialXValidation", " ".join(message.split()), site))
    return findings


def package(layer: str, out: str) -> list[str]:
    """Package the layer and everything it depends on into out (.usdz), through a temporary file
    that is removed when packaging fails. Returns the packaged files (relative to the package)."""
    out_path = Path(out)
    if out_path.suffix != ".usdz":
        raise UsageError(f"package output must end in .usdz, got {out}")
    if not Path(layer).is_file():
        raise InputError(f"no such file: {layer}")
    if not out_path.parent.is_dir():
        raise InputError(f"output folder {out_path.parent} does not exist")
    tmp = out_path.with_name(f".{out_path.stem}.tmp{os.getpid()}.usdz")
    try:
        with usd_diagnostics() as warnings:
            open_stage(layer)  # a clear error for an unreadable layer
            try:
                ok = UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(Path(layer).resolve())), str(tmp))
            except Tf.ErrorException as exc:
                raise InputError(f"cannot package {layer}: {tf_message(exc)}") from None
        if not ok:
            why = warnings[0] if warnings else "USD could not write the usdz"
            raise InputError(f"cannot package {layer}: {why}")
        _value_form_package(tmp)
        with usd_diagnostics():
            zip_file = Sdf.ZipFile.Open(str(tmp))
            names = list(zip_file.GetFileNames()) if zip_file else []
        os.replace(tmp, out_path)
    finally:
        tmp.unlink(missing_ok=True)
    return names


def _value_form_package(usdz: Path) -> None:
    """Rewrite the package usdz with every BTF's integer coefficient textures (JPEG XL) in their EXR
    value form (docs/FORMAT.md, section 5): USD's packaging rules allow only some image types in
    a .usdz (PNG, JPEG, EXR, AVIF), and the validators report any other. The decoded BTF is the
    same; the package is larger than the bake by what the integer textures save."""
    with zipfile.ZipFile(usdz) as zf:
        names = zf.namelist()
        if not any(n.endswith(".jxl") for n in names):
            return
        work = Path(tempfile.mkdtemp(prefix="usdbtf-package-", dir=usdz.parent))
        zf.extractall(work)
    try:
        dropped = set()
        for name in names:
            if Path(name).suffix in (".usd", ".usda", ".usdc"):
                dropped |= _value_form_layer(work, name)
        kept = [n for n in names if n not in dropped]
        added = sorted({str(p.relative_to(work)) for p in work.rglob("*.exr")} - set(names))
        rewritten = usdz.with_name(usdz.name + ".values")
        writer = Sdf.ZipFileWriter.CreateNew(str(rewritten))
        for name in kept + added:  # the root layer stays first, as a .usdz requires
            writer.AddFile(str(work / name), name)
        writer.Save()
        os.replace(rewritten, usdz)
    finally:
        shutil.rmtree(work, ignore_errors=True)
        usdz.with_name(usdz.name + ".values").unlink(missing_ok=True)


def _value_form_layer(work: Path, name: str) -> set[str]:
    """Rewrite the BTF shaders of the layer work/name that author integer coefficient textures to
    the value form; returns the package names of the integer textures it no longer uses."""
    from usdbtf.formats.textures import to_value_textures  # image I/O only when a package needs it

    layer = Sdf.Layer.FindOrOpen(str(work / name))
    folder = (work / name).parent
    dropped: list[str] = []

    def visit(path):
        spec = layer.GetPropertyAtPath(path.AppendProperty("btf:viewComponents")) if path.IsPrimPath() else None
        if spec is None:
            return
        prim = layer.GetPrimAtPath(path)
        value = lambda attr: prim.attributes[attr].default if attr in prim.attributes else None  # noqa: E731
        w, h = value("btf:resolution")
        for side in ("view", "light"):
            exponents = [a.path for a in (value(f"btf:{side}Exponents") or [])]
            if not exponents:
                continue
            coeffs = [a.path for a in value(f"btf:{side}Coefficients")]
            counts = list(value(f"btf:{side}Components") or [])
            values = to_value_textures(folder, coeffs, exponents, counts, (h, w), f"{side}_coeffs")
            prim.attributes[f"btf:{side}Coefficients"].default = Sdf.AssetPathArray(values)
            prim.attributes[f"btf:{side}Exponents"].default = Sdf.AssetPathArray([])
            dropped.extend(str((folder / n).resolve().relative_to(work.resolve())) for n in coeffs + exponents)

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    if dropped:
        layer.Save()
    return set(dropped)
