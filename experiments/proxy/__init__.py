"""The project's scene against the real LIBERO-PRO tasks: the proxy check and the real column."""
