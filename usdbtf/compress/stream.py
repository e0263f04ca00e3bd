"""compress_store: raw store -> compressed BTF (paper 3.4), by the method the settings name.

Every method streams blocks of texels from the raw store (blocks.py) and has its own module:

- tucker.py, the Tucker transform (the default: a relative, lossy target without beta);
- nmf_pca.py, the paper's per-texel NMF with a PCA of the factors (CompressSettings.method
  "nmf-pca", and always for an absolute or lossless target or a beta).

Before either, a relative target needs the levels of the level-normalised BTF (levels.py): from
the sums the bake kept beside its raw store, or else one pass over it. The values compressed are
then the square roots of the BTF's (a decoder squares the sum: formats/compressed.py), so that an
error is spread the way sRGB and the eye spread it; absolute and lossless targets compress the
values as they are.
"""

from __future__ import annotations

import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

from usdbtf.compress import nmf_pca, tucker
from usdbtf.compress.blocks import Steps, texel_blocks
from usdbtf.compress.checkpoint import Checkpoint
from usdbtf.compress.levels import Levels, levels_from_sums, measure_levels
from usdbtf.core.compress_settings import CompressSettings
from usdbtf.core.progress import Progress, no_progress
from usdbtf.core.version import __version__
from usdbtf.formats.compressed import TUCKER
from usdbtf.formats.store import RawStore

# The Tucker transform's checkpoint (and its cores), in the compressed folder until it is published.
CHECKPOINT_DIR = ".checkpoint"


def compress_store(
    raw_dir: Path,
    out_dir: Path,
    settings: CompressSettings | None = None,
    progress: Progress | None = None,
    units: Callable | None = None,
    resume: bool = False,
) -> dict:
    """Compress the raw store in raw_dir into the (new) folder out_dir. Returns the report.

    resume: out_dir may hold a compression of this raw store cut short (killed): the Tucker
    transform continues it from its checkpoint (checkpoint.py; the same bytes), anything else
    there is removed first; a finished one keeps its checkpoint in out_dir, so that it is not
    repeated when what comes after it (publishing) is cut short. Without resume out_dir must be new.

    units: where the Tucker transform's passes over the raw store run (tucker.run_here, the
    default: this process; usdbtf.pipeline.cluster.ClusterUnits: a Dask cluster's workers, which see
    raw_dir and out_dir at the same paths); the same bytes either way. The NMF runs here.

    The report: raw_bytes (float32 RGB, H*W*D*D*3*4 as the paper counts them), compressed_bytes
    (the files written), ratio (raw / compressed), rmse (over all BTF values, against the raw
    store), relative_rmse (over the BTF's RMS), normalised_rmse (the same on the level-normalised
    BTF: what a relative target bounds), nmf_rmse (the factors before PCA), target_met, ranks
    (mean, max, histogram), components, slice_flip, seconds.
    """
    from threadpoolctl import threadpool_limits

    settings = settings or CompressSettings()
    t_start = time.perf_counter()
    store = RawStore(raw_dir)
    lay = store.layout
    h, w, n, l = lay.height, lay.width, lay.views, lay.lights
    blocks = texel_blocks(h, w, lay.texel_block, max(1, settings.block_bytes // (n * l * 3 * 4)))
    out_dir = Path(out_dir)
    normalise = settings.relative and not settings.lossless
    encoding = TUCKER if settings.tucker else "sqrt" if normalise else "linear"
    kept = store.level_sums() if normalise else None  # a relative target's encodings are square roots
    levels_pass = normalise and kept is None
    passes = (3 if settings.tucker else 2) + levels_pass  # over the raw store (the NMF's encode passes come on top)
    steps = Steps(progress or no_progress, passes * h * w)
    # what a checkpoint must be of: these settings, and this raw store (its shape, and its sum of squares)
    key = {
        "settings": settings.to_json(),
        "shape": list(lay.shape),
        "dtype": lay.dtype,
        "blocks": blocks,
        "squares": kept.squares if kept is not None else None,
        "usdbtf": __version__,
    }
    checkpoint = _checkpoint_for(out_dir, key, settings.tucker, resume)
    if checkpoint is not None and checkpoint.get("report") is not None:
        steps.texels_done(steps.total - steps.done)
        return checkpoint.get("report")["report"]

    timings: dict = {}
    with threadpool_limits(1), ThreadPoolExecutor(settings.threads) as pool:
        t = time.perf_counter()
        if levels_pass:
            levels = measure_levels(store, blocks, pool, steps.texels_done, encoding)
        elif normalise:
            levels = levels_from_sums(kept, lay)
        else:
            levels = Levels.unit(h, w, n, l)
        timings["levels"] = time.perf_counter() - t
        if not settings.tucker:
            return nmf_pca.compress(
                store, out_dir, settings, blocks, levels, encoding, normalise, steps, pool, timings, t_start
            )
        report = tucker.compress_store(
            store, out_dir, settings, blocks, levels, pool, units, steps, timings, t_start, checkpoint, passes
        )
    if resume:
        checkpoint.save("report", report=report)
    else:
        shutil.rmtree(checkpoint.folder)
    return report


def _checkpoint_for(out_dir: Path, key: dict, tucker_transform: bool, resume: bool) -> Checkpoint | None:
    """The Tucker transform's checkpoint in out_dir (created here; continued on a resume when it is
    of `key`), None for the NMF-PCA, which restarts. Whatever out_dir held that cannot be continued
    is removed."""
    checkpoint = None
    if resume and out_dir.exists():
        checkpoint = Checkpoint(out_dir / CHECKPOINT_DIR, key) if tucker_transform else None
        if checkpoint is None or not checkpoint.passes:
            shutil.rmtree(out_dir)  # cut short before its first save, or not resumable (nmf-pca), or of other settings
            checkpoint = None
    out_dir.mkdir(parents=True, exist_ok=resume)
    if tucker_transform and checkpoint is None:
        checkpoint = Checkpoint(out_dir / CHECKPOINT_DIR, key, enabled=resume)
    return checkpoint
