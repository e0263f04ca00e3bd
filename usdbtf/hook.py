"""The entry point that DCC export hooks import (docs/HOOKS.md): `usdbtf.hook.process_stage(stage, ...)`.

The work is the pipeline's (usdbtf.pipeline.hook); this module keeps the name that hook snippets
in Maya, Houdini and Blender already use.
"""

from usdbtf.pipeline.hook import process_stage

__all__ = ["process_stage"]
