"""One Drake LeafSystem per block of Fig. 2.3: thin wrappers over the pure code."""
