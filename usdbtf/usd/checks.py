"""`usdbtf validate` and `usdbtf package`: UsdValidation over a stage, and usdz packaging."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from pxr import Sdf, Tf, UsdUtils, UsdValidation

from ..errors import InputError, UsageError
from .diagnostics import tf_message, usd_diagnostics
from .read import open_stage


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
    findings = [Finding(severity.get(e.GetType(), "Info"), e.GetIdentifier(), " ".join(e.GetMessage().split()),
                        tuple(s for s in map(_site, e.GetSites()) if s)) for e in errors]
    return sorted(findings, key=lambda f: (f.severity != "Error", f.identifier, f.sites, f.message))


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
        with usd_diagnostics():
            zip_file = Sdf.ZipFile.Open(str(tmp))
            names = list(zip_file.GetFileNames()) if zip_file else []
        os.replace(tmp, out_path)
    finally:
        tmp.unlink(missing_ok=True)
    return names
