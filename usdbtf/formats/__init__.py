"""Layer 2, the storage formats: the raw store, the published textures, the compressed form and the
BTF reader, images. They read and write files; they open no USD stage (docs/DEVELOPING.md, layers)."""
