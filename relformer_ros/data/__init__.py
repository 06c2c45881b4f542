"""Posed image data: dataset readers, pair mining, transforms and the synthetic renderer."""
