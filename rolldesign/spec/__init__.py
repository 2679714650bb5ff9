"""Input: spec file bytes -> a validated Spec (schema, line map, cross-field checks, grid, recorded inputs)."""
