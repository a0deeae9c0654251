"""Motion and navigation, and the `visnav` command line."""
