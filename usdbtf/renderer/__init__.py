"""The reference renderer, a stage of layer 3 (docs/RENDERING.md): it renders a RenderScene whose
surfaces carry BTFs, reading only what a bake publishes (usdbtf.formats), never the baker's stages.
usdbtf.render(...) reads the scene and calls it."""
