# Real-time CPU preset: the shipped model's architecture (chosen by measurement, docs/model.md).
# Copy of relformer_ros.model.config preset 'cpu'; load with relformer_ros.config.load(ModelConfig, path).
preset: cpu
variant: transformer
rotation_repr: 6d
translation_frame: reference
input_size: [224, 224]
normalization_mean: [0.485, 0.456, 0.406]
normalization_std: [0.229, 0.224, 0.225]
backbone: {name: efficientnet-lite0, pretrained: true, weights_path: null, freeze: false,
  frozen_stages: 0}
trans:
  endpoint: reduction_4
  pool: 2
  pool_mode: average
  pair_kernel: 3
  transformer: {d_model: 256, layers: 2, heads: 4, ff: 512, dropout: 0.1}
rot:
  endpoint: reduction_3
  pool: 4
  pool_mode: average
  pair_kernel: 3
  transformer: {d_model: 256, layers: 2, heads: 4, ff: 512, dropout: 0.1}
