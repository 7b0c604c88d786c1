"""Temporal cleanup of a fused motion, each stage with plain arrays in and out:
gaps (every joint in every frame), filters (zero-phase Butterworth, One Euro), bones
(constant lengths keeping directions), feet (contacts held on the floor), quality (figures
without ground truth). See docs/method.md, "The robust method"."""
