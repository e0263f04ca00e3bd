"""The reference renderer: USD scenes whose meshes carry BTF materials (DESIGN section 7).

It reads only what a bake publishes (the BTF material and its textures), never the baker's
internals: nothing here imports usdbtf.precompute or usdbtf.shade.
"""
