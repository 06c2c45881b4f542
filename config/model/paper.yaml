# The paper's Relformer (EfficientNet backbone, C_h 512, 6 layers, 8 heads, FF 2048).
# Copy of relformer_ros.model.config preset 'paper'; load with relformer_ros.config.load(ModelConfig, path).
preset: paper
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
  pool: 1
  transformer: {d_model: 512, layers: 6, heads: 8, ff: 2048, dropout: 0.1}
rot:
  endpoint: reduction_3
  pool: 1
  transformer: {d_model: 512, layers: 6, heads: 8, ff: 2048, dropout: 0.1}
