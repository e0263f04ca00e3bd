"""Data package: usdbtf's codeless USD schema (schema.usda, and the plugInfo.json and
generatedSchema.usda generated from it by python -m usdbtf.usd.schema_gen)."""
