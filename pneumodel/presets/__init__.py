"""Parameter presets as TOML data (``thesis.toml``: thesis Tables I and II)."""
