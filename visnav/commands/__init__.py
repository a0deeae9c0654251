"""The `visnav` sub-commands, one module per family; each module's PARSERS maps a command name to the
function that fills its argparse parser (arguments, epilog example, and `run` as the parser default)."""
