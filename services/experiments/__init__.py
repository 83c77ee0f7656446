"""Analysis and figures of the paper's experiments (scenarios/*.toml, DESIGN.md section 5)."""
