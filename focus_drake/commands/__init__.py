"""One module per ``focus-drake`` verb (see focus_drake.cli)."""
