"""How every compression walks the raw store: rectangles of texels inside its chunks, the pieces a
thread takes of one, and the progress over all passes."""

from __future__ import annotations

from usdbtf.core.progress import Progress

# Texels per task handed to a thread (small enough to balance 2 threads over a block).
PIECE = 4


def texel_blocks(height: int, width: int, chunk: int, texels: int) -> list[tuple[int, int, int, int]]:
    """Rectangles (iv0, iv1, iu0, iu1) of at most `texels` texels, inside the raw store's chunks."""
    bw = min(chunk, width, texels)
    bh = min(chunk, height, max(1, texels // bw))
    out = []
    for r0 in range(0, height, chunk):
        for c0 in range(0, width, chunk):
            r_end, c_end = min(r0 + chunk, height), min(c0 + chunk, width)
            for iv in range(r0, r_end, bh):
                for iu in range(c0, c_end, bw):
                    out.append((iv, min(iv + bh, r_end), iu, min(iu + bw, c_end)))
    return out


class Steps:
    """The compression's progress: texels done of the texels its passes will go through (a pass
    that the NMF-PCA's encoding adds raises the total)."""

    def __init__(self, progress: Progress, total: int):
        self.progress = progress
        self.total = total
        self.done = 0

    def texels_done(self, m: int) -> None:
        self.done += m
        self.progress("compress", self.done, self.total)
