//! Horizontal curves: tangent/spiral/arc segmentation and radius estimates.
