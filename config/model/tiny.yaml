# Contract-test preset: 64x64 input, bundled Lite0 weights, one small layer per branch.
# Copy of relformer_ros.model.config preset 'tiny'; load with relformer_ros.config.load(ModelConfig, path).
preset: tiny
variant: transformer
rotation_repr: 6d
translation_frame: reference
input_size: [64, 64]
normalization_mean: [0.485, 0.456, 0.406]
normalization_std: [0.229, 0.224, 0.225]
backbone: {name: efficientnet-lite0, pretrained: true, weights_path: null, freeze: false,
  frozen_stages: 0}
trans:
  endpoint: reduction_4
  pool: 1
  transformer: {d_model: 32, layers: 1, heads: 2, ff: 64, dropout: 0.1}
rot:
  endpoint: reduction_3
  pool: 1
  transformer: {d_model: 32, layers: 1, heads: 2, ff: 64, dropout: 0.1}
