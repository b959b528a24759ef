"""Applications on top of the library, which never imports them: the command, comparisons, reports, plots, sweeps."""
