"""Layer 5, the tools beside the bake: render, compare and validate-bake, previews and the sample
tiles (docs/DEVELOPING.md, layers)."""
