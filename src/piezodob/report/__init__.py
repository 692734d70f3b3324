"""Report layer: figures (matplotlib, headless) and the self-contained HTML report."""
