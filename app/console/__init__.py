"""The viser web console: the operator's page and the state history it draws from. Talks
to a core only over the bus (``app.wire``)."""
