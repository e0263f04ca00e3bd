"""UsdUVTexture nodes feeding a UsdPreviewSurface input, read as TextureInput data (the image through
usdbtf.formats.images, its wrap, scale, bias, fallback and UsdTransform2d)."""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdShade

from usdbtf.core.materials import TextureInput
from usdbtf.errors import InputError
from usdbtf.formats.images import read_texture


def input_source(inp: UsdShade.Input, warnings: list[str]):
    """What feeds a shader input: ('output', UsdShade.Output) for a node's output, or
    ('value', attribute) for a value authored on the input itself or on the Material or
    NodeGraph interface input it is connected to; None if nothing is authored."""
    if inp.HasConnectedSource():
        attrs = inp.GetValueProducingAttributes(shaderOutputsOnly=False)
        if attrs:
            if UsdShade.Output.IsOutput(attrs[0]):
                return "output", UsdShade.Output(attrs[0])
            return "value", attrs[0]
    elif inp.GetAttr().HasAuthoredConnections():
        targets = ", ".join(str(t) for t in inp.GetAttr().GetConnections())
        warnings.append(
            f"{inp.GetAttr().GetPath()}: connected to {targets}, which does not exist: "
            "using the input's own value or default"
        )
    return ("value", inp.GetAttr()) if inp.GetAttr().HasAuthoredValue() else None


def token(shader: UsdShade.Shader, name: str, default: str, time: Usd.TimeCode) -> str:
    """A token (or string) input's value, `default` where unset."""
    inp = shader.GetInput(name)
    value = inp.Get(time) if inp else None
    return str(value) if value else default


def uv_texture(tex: UsdShade.Shader, output: str, key: str, time: Usd.TimeCode, warnings: list[str]) -> TextureInput:
    """The texture of node `tex` read through its output `output` (rgb, r, g, b or a) for input `key`."""
    file_input = tex.GetInput("file")
    asset = file_input.Get(time) if file_input else None
    path = asset.resolvedPath if asset is not None else ""
    if not path:
        raw = asset.path if asset is not None else ""
        raise InputError(f"{tex.GetPath()}: texture file {raw!r} not found")
    channels = {"rgb": (0, 1, 2), "r": (0,), "g": (1,), "b": (2,), "a": (3,)}.get(output)
    if channels is None:
        raise InputError(f"{tex.GetPath()}: unsupported UsdUVTexture output {output!r}")
    color_space = token(tex, "sourceColorSpace", "auto", time)
    image = read_texture(path, color_space=color_space, is_color=(key in ("diffuseColor", "specularColor")))

    def vec4(name, default):
        inp = tex.GetInput(name)
        v = inp.Get(time) if inp else None
        return np.asarray(default if v is None else v, np.float32)

    st_matrix, st_offset = st_transform(tex, time, warnings)
    return TextureInput(
        image=image,
        channels=channels,
        wrap_s=token(tex, "wrapS", "useMetadata", time),
        wrap_t=token(tex, "wrapT", "useMetadata", time),
        scale=vec4("scale", (1, 1, 1, 1)),
        bias=vec4("bias", (0, 0, 0, 0)),
        fallback=vec4("fallback", (0, 0, 0, 1)),
        path=path,
        st_matrix=st_matrix,
        st_offset=st_offset,
    )


def st_transform(tex: UsdShade.Shader, time: Usd.TimeCode, warnings: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The affine map of a UsdTransform2d feeding the texture's st (identity without one):
    scale, then rotate counter-clockwise by `rotation` degrees, then translate, as
    UsdPreviewSurface specifies. Any other node there is read as the st primvar itself."""
    inp = tex.GetInput("st")
    source = input_source(inp, warnings) if inp else None
    node = UsdShade.Shader(source[1].GetPrim()) if source and source[0] == "output" else None
    if not node or node.GetIdAttr().Get() != "UsdTransform2d":
        return np.eye(2), np.zeros(2)

    def value(name, default):
        i = node.GetInput(name)
        v = i.Get(time) if i else None
        v = np.asarray(default if v is None else v, np.float64)
        if not np.all(np.isfinite(v)):
            raise InputError(f"{node.GetPath()}.inputs:{name} is not finite")
        return v

    scale = value("scale", (1.0, 1.0))
    angle = np.radians(float(value("rotation", 0.0)))
    c, s = np.cos(angle), np.sin(angle)
    # Row vectors: st @ (diag(scale) @ R^T), R the counter-clockwise rotation.
    matrix = np.diag(scale) @ np.array([[c, s], [-s, c]])
    return matrix, value("translation", (0.0, 0.0))
