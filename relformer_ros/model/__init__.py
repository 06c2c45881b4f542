"""The Relformer relative pose regressor: backbone, aggregation, heads, loss, checkpoints."""
