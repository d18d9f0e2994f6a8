"""Parameter sweeps: the varied inputs, the designs that sample them, and their runs."""
