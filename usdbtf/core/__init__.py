"""Layer 1, plain types and maths: the tile scene, materials and the BRDF, directions, sampling, the
render scene, camera, lights and UV charts, and the settings every stage receives. No file I/O,
no pxr (docs/DEVELOPING.md, layers)."""
