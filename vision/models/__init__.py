"""Trained site-classifier model shipped with the package (``site_pnn.npz``)."""
