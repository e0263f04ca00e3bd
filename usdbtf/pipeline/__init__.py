"""Layer 5, orchestration: the bake (tile and scene form), its settings' budget, work area, cluster,
cache and publishing, and the hook that export pipelines call (docs/DEVELOPING.md, layers)."""
