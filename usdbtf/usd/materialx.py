"""The fallback as a MaterialX standard_surface network, in the material's `mtlx` render context.

Renderers that prefer MaterialX (Storm with hdMtlx, Karma, Arnold) read `outputs:mtlx:surface`
before `outputs:surface`. The network shows the same maps as the UsdPreviewSurface fallback
(docs/USD.md#the-fallback), as MaterialX 1.39 nodes:

    texcoord -> multiply (1 / repeat)  -> image nodes (one per map)
    diffuse colour   -> base_color (base 1, metalness 0)
    specular colour  -> specular_IOR (1 + sqrt F0) / (1 - sqrt F0), specular 1: the dielectric whose
                        Fresnel at normal incidence is the fallback's F0
    roughness        -> specular_roughness
    normal           -> normalmap -> normal
    opacity          -> opacity (a tile with holes)
    height           -> displacement (scaled to scene units) -> outputs:mtlx:displacement

Neither standard_surface nor OpenPBR has an occlusion input (only UsdPreviewSurface and glTF do),
so the occlusion map stays with the UsdPreviewSurface fallback.

`materialx_document` translates the authored prims back into a MaterialX document, so that
MaterialX's own validation (`validate_materialx`) checks what the stage holds. The `materialx`
package is needed only for that (the `test` extra installs it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pxr import Gf, Sdf, Usd, UsdShade

from usdbtf.core.record import BakeRecord
from usdbtf.errors import InputError

RENDER_CONTEXT = "mtlx"
MATERIALX_VERSION = "1.39"
NODE_PREFIX = "usdbtf_mtlx_"
# F0 at most this much: its IOR (1 + sqrt F0) / (1 - sqrt F0) stays finite (F0 0.9: IOR 37).
MAX_SQRT_F0 = 0.95
T = Sdf.ValueTypeNames
# MaterialX types as USD value types (usdMtlx's mapping).
USD_TYPES = {
    "float": T.Float,
    "color3": T.Color3f,
    "vector2": T.Float2,
    "vector3": T.Float3,
    "integer": T.Int,
    "string": T.String,
    "filename": T.Asset,
    "surfaceshader": T.Token,
    "displacementshader": T.Token,
}

MATERIALX_TYPES = {usd: mtlx for mtlx, usd in USD_TYPES.items() if usd != T.Token}


@dataclass(frozen=True)
class Link:
    """An input connected to another node's `out`."""

    node: str


@dataclass
class Node:
    name: str
    nodedef: str  # e.g. ND_image_color3
    type: str  # its output's MaterialX type
    inputs: dict[str, tuple[str, object]] = field(default_factory=dict)  # name -> (type, value or Link)


def fallback_network(record: BakeRecord, prefix: str, repeat: tuple[float, float]) -> list[Node]:
    """The network's nodes for a bake whose fallback maps are record.fallback (asset paths under
    prefix, as bake_layer authors them); the surface node is named "surface"."""
    files = {"diffuseColor": record.albedo, **record.fallback}
    asset = lambda key: f"{prefix}/{files[key]}" if prefix else files[key]  # noqa: E731
    nodes = [
        Node("st", "ND_texcoord_vector2", "vector2"),
        Node(
            "tile_st",
            "ND_multiply_vector2",
            "vector2",
            {"in1": ("vector2", Link("st")), "in2": ("vector2", (1.0 / repeat[0], 1.0 / repeat[1]))},
        ),
    ]

    def image(name: str, key: str, kind: str) -> str:
        inputs = {"file": ("filename", asset(key)), "texcoord": ("vector2", Link("tile_st"))}
        nodes.append(Node(name, f"ND_image_{kind}", kind, inputs))
        return name

    surface = {
        "base": ("float", 1.0),
        "base_color": ("color3", Link(image("diffuse", "diffuseColor", "color3"))),
        "metalness": ("float", 0.0),
        "specular": ("float", 1.0),
    }
    if "specularColor" in files:
        # The specular map is grey: its red channel is F0.
        image("f0", "specularColor", "float")
        nodes += [
            Node("sqrt_f0", "ND_sqrt_float", "float", {"in": ("float", Link("f0"))}),
            Node(
                "root",
                "ND_clamp_float",
                "float",
                {"in": ("float", Link("sqrt_f0")), "low": ("float", 0.0), "high": ("float", MAX_SQRT_F0)},
            ),
            Node("ior_num", "ND_add_float", "float", {"in1": ("float", 1.0), "in2": ("float", Link("root"))}),
            Node("ior_den", "ND_subtract_float", "float", {"in1": ("float", 1.0), "in2": ("float", Link("root"))}),
            Node(
                "ior",
                "ND_divide_float",
                "float",
                {"in1": ("float", Link("ior_num")), "in2": ("float", Link("ior_den"))},
            ),
        ]
        surface["specular_IOR"] = ("float", Link("ior"))
    if "roughness" in files:
        surface["specular_roughness"] = ("float", Link(image("roughness", "roughness", "float")))
    if "normal" in files:
        image("normal_map", "normal", "vector3")
        nodes.append(Node("bent_normal", "ND_normalmap_float", "vector3", {"in": ("vector3", Link("normal_map"))}))
        surface["normal"] = ("vector3", Link("bent_normal"))
    if "opacity" in files:
        image("coverage", "opacity", "float")
        nodes.append(Node("opacity", "ND_convert_float_color3", "color3", {"in": ("float", Link("coverage"))}))
        surface["opacity"] = ("color3", Link("opacity"))
    nodes.append(Node("surface", "ND_standard_surface_surfaceshader", "surfaceshader", surface))
    if "displacement" in files:
        image("height", "displacement", "float")
        height_scale = repeat[0] / record.tile_size[0]  # metres of tile to scene units
        nodes.append(
            Node(
                "displacement",
                "ND_displacement_float",
                "displacementshader",
                {"displacement": ("float", Link("height")), "scale": ("float", height_scale)},
            )
        )
    return nodes


def _usd_value(kind: str, value):
    if kind == "filename":
        return Sdf.AssetPath(value)
    if kind == "vector2":
        return Gf.Vec2f(*value)
    if kind in ("vector3", "color3"):
        return Gf.Vec3f(*value)
    return value


def author_materialx(stage: Usd.Stage, mat: UsdShade.Material, nodes: list[Node]) -> None:
    """Author `nodes` under the material (replacing an earlier bake's) and connect its mtlx outputs."""
    base = mat.GetPath()
    for child in mat.GetPrim().GetChildren():
        if child.GetName().startswith(NODE_PREFIX):
            stage.RemovePrim(child.GetPath())
    shaders = {}
    for node in nodes:
        shader = UsdShade.Shader.Define(stage, base.AppendChild(NODE_PREFIX + node.name))
        shader.SetShaderId(node.nodedef)
        shaders[node.name] = (shader, shader.CreateOutput("out", USD_TYPES[node.type]))
    for node in nodes:
        shader = shaders[node.name][0]
        for name, (kind, value) in node.inputs.items():
            inp = shader.CreateInput(name, USD_TYPES[kind])
            if isinstance(value, Link):
                inp.ConnectToSource(shaders[value.node][1])
            else:
                inp.Set(_usd_value(kind, value))
                if kind == "filename":
                    inp.GetAttr().SetColorSpace("lin_rec709" if node.type == "color3" else "raw")
    mat.CreateSurfaceOutput(RENDER_CONTEXT).ConnectToSource(shaders["surface"][1])
    if "displacement" in shaders:
        mat.CreateDisplacementOutput(RENDER_CONTEXT).ConnectToSource(shaders["displacement"][1])
    else:
        mat.GetPrim().RemoveProperty(f"outputs:{RENDER_CONTEXT}:displacement")
    # UsdMtlx's MaterialXConfigAPI: readers upgrade a network without a version as MaterialX 1.38.
    mat.GetPrim().AddAppliedSchema("MaterialXConfigAPI")
    mat.GetPrim().CreateAttribute("config:mtlx:version", T.String, custom=False).Set(MATERIALX_VERSION)


def materialx_document(mat: UsdShade.Material):
    """The material's mtlx network as a MaterialX document (its nodes, values and connections as the
    stage holds them), with the standard library attached for validation."""
    try:
        import MaterialX as mx
    except ImportError:
        raise InputError("checking MaterialX networks needs the materialx package (pip install materialx)") from None
    library = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), library)
    doc = mx.createDocument()
    doc.setDataLibrary(library)
    made = {}
    shaders = [UsdShade.Shader(p) for p in mat.GetPrim().GetChildren() if p.GetName().startswith(NODE_PREFIX)]
    for shader in shaders:
        nodedef = library.getNodeDef(str(shader.GetIdAttr().Get()))
        if nodedef is None:
            raise InputError(f"{shader.GetPath()}: {shader.GetIdAttr().Get()} is not a MaterialX node definition")
        made[shader.GetPath()] = doc.addNode(nodedef.getNodeString(), shader.GetPrim().GetName(), nodedef.getType())
    for shader in shaders:
        node = made[shader.GetPath()]
        for inp in shader.GetInputs():
            name = inp.GetBaseName()
            definition = library.getNodeDef(str(shader.GetIdAttr().Get())).getActiveInput(name)
            # An input the node does not define keeps its USD type, so that validation names it.
            kind = definition.getType() if definition else MATERIALX_TYPES.get(inp.GetTypeName(), "string")
            sources = inp.GetConnectedSources()[0]
            if sources:
                node.addInput(name, kind).setConnectedNode(made[sources[0].source.GetPrim().GetPath()])
            elif kind == "filename":
                node.setInputValue(name, inp.Get().path, kind)
            else:
                value = inp.Get()
                vector = {"vector2": mx.Vector2, "vector3": mx.Vector3, "color3": mx.Color3}.get(kind)
                node.setInputValue(name, vector(*value) if vector else value, kind)
    material = doc.addMaterialNode(mat.GetPrim().GetName())
    for output, terminal in (("surface", "surfaceshader"), ("displacement", "displacementshader")):
        source = mat.GetOutput(f"{RENDER_CONTEXT}:{output}")
        connected = source.GetConnectedSources()[0] if source else []
        if connected:
            material.addInput(terminal, terminal).setConnectedNode(made[connected[0].source.GetPrim().GetPath()])
    return doc


def validate_materialx(mat: UsdShade.Material) -> tuple[bool, str]:
    """MaterialX's document validation of the material's mtlx network: (valid, its messages)."""
    return materialx_document(mat).validate()
