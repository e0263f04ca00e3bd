"""Layer 2, the storage formats: the raw store, the bake record, the published textures and the
BTF reader, images. They read and write files; they open no USD stage (docs/DEVELOPING.md, layers)."""
