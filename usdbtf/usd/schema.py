"""usdbtf's codeless USD schemas (schemas/): names, and their registration with USD.

USD builds its schema and validation registries once, from the plugins known at that moment, so
usdbtf registers its plugin when it is imported (usdbtf/__init__.py). A host that built its
registries first (or that never imports usdbtf, like a DCC's USD viewer) finds the plugin through
PXR_PLUGINPATH_NAME: `usdbtf env` prints the line.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

log = logging.getLogger("usdbtf")

PLUGIN_NAME = "usdBtf"
LIBRARY_PREFIX = "UsdBtf"
BAKE_API = "BtfBakeSettingsAPI"  # on a Material: the tile and bake settings
SURFACE_API = "BtfSurfaceAPI"  # on the Shader of outputs:usdbtf:surface: the baked BTF
RENDER_CONTEXT = "usdbtf"  # the material output outputs:usdbtf:surface
SCHEMA_VERSION = 1

_registered = False


def schema_dir() -> Path:
    """The folder holding plugInfo.json: usdbtf/schemas when installed (the package usdbtf.schemas),
    schemas/ beside usdbtf/ in a checkout (the code imported from the source tree, as pytest does
    from the repository root)."""
    package = Path(__file__).resolve().parent.parent
    for folder in (package / "schemas", package.parent / "schemas"):
        if (folder / "schema.usda").is_file():
            return folder
    raise RuntimeError(
        f"usdbtf's schema files are missing (looked in {package / 'schemas'} and "
        f"{package.parent / 'schemas'}); reinstall usdbtf"
    )


def env_line() -> str:
    """The environment setting that lets any USD host find the schema: the schema folder ahead of
    the PXR_PLUGINPATH_NAME already set (hosts rely on theirs)."""
    current = [p for p in os.environ.get("PXR_PLUGINPATH_NAME", "").split(os.pathsep) if p and p != str(schema_dir())]
    return "PXR_PLUGINPATH_NAME=" + os.pathsep.join([str(schema_dir()), *current])


def has_applied_schema(prim, name: str) -> bool:
    """Whether the API schema `name` is applied to prim, also where USD does not know the schema
    (plugin not registered): then GetAppliedSchemas leaves it out, but the composed apiSchemas
    metadata still lists it."""
    if name in prim.GetAppliedSchemas():
        return True
    listed = prim.GetMetadata("apiSchemas")
    return listed is not None and name in listed.ApplyOperations([])


def register_plugin() -> None:
    """Register the plugin (schemas and validator metadata; usdbtf.usd.plugin.register adds the
    validators' code). Idempotent."""
    global _registered
    if _registered:
        return
    _registered = True
    if not (schema_dir() / "plugInfo.json").is_file():  # only while schema_gen makes it the first time
        return
    from pxr import Plug, Usd

    Plug.Registry().RegisterPlugins(str(schema_dir()))
    if Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(SURFACE_API) is None:
        log.warning(
            "USD built its schema registry before usdbtf was imported, so the BTF schemas are "
            "unknown in this process (the data still reads); set %s",
            env_line(),
        )
