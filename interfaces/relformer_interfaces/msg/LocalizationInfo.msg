# How the relocalizer handled one camera frame: published on `localization_info` for every
# frame it processed, localized or not, stamped like `pose` with the image's own stamp, so a
# pose and its info are joined by stamp.

# stamp: the image's stamp; frame_id: the node's map frame.
std_msgs/Header header
# true when a pose was published for this frame.
bool localized
# What made the pose: "absolute" (2D-3D against the anchors' points), "relative" (generalized
# relative pose to several anchors) or "relformer" (the fused Relformer candidates). Empty when
# not localized.
string method
# Inliers and matches of the geometric pose, or of the geometric attempt that did not verify
# (0 when the geometric stage did not run, geometry.mode relformer).
uint32 num_inliers
uint32 num_matches
# Why the geometric stage did not verify when the pose came from relformer; why the frame was
# not localized when it was not; empty otherwise.
string reason
# Retrieved anchors (best first) and their descriptor similarities.
uint32[] anchor_ids
float32[] similarities
# The localizer's own time for this frame, milliseconds.
float32 inference_ms
