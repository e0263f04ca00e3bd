"""usdbtf's USD plugin, registered in one call: the schemas and validator metadata first (before
anything builds USD's registries), then the validators' code, which needs the schemas' names."""

from __future__ import annotations


def register() -> None:
    """Register the plugin and usdbtf's validators. Idempotent."""
    from usdbtf.usd.schema import register_plugin

    register_plugin()
    from usdbtf.usd.validators import register_validators  # imports pxr's validation: after the plugin is known

    register_validators()
