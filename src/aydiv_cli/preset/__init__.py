"""The preset, the composition root of the configuration: `schema.Preset` composes every
section's config model (dataset, source, depth, model, train, augment, infer, eval), and
`loader` finds, merges (`base:`), overrides (`--set`), validates and hashes preset files.

It sits above the section configs it composes and below every consumer of a preset.
"""
