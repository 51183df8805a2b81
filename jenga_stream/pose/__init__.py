"""Stage 2: ZebraPose-style 6DoF pose per detected box (SPEC section 6, step 2).

encoding.py (hierarchical binary surface code), symmetry.py (canonical symmetric pose),
raycast.py (exact per-pixel model coordinates of a posed convex model), decoding.py
(code image -> 2D-3D correspondences -> RANSAC PnP -> refined pose).
"""
