"""The offline studies: the paper's experiments and their reports, long runs, and the
residual analysis of recorded runs. Nothing live imports them."""
