"""The 3DGS-Avatar-style deformable Gaussian avatar (in progress): skinning field so far."""
