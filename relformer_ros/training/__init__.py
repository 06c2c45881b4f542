"""Training: config, frames and pairs, frozen-backbone feature bank, the training loop."""
