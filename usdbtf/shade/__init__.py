"""The render pass kernels: direct light now, interreflections through the point network later."""
