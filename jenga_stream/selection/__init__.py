"""Object selection (SPEC section 6, steps 3-6): which pose hypotheses are safe to grasp.

- :mod:`.silhouette` — amodal silhouettes at estimated poses, visibility ratios.
- :mod:`.filters` — one function per filter, each returning a boolean mask over
  all candidates (vision, top layer, structural, pose confidence) plus heights.
- :mod:`.select` — the composition, ranking, top-k and reason codes.
"""
