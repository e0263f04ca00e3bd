"""The USD boundary: the only package that imports pxr."""
