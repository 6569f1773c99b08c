"""The bus protocol and its transport: the typed messages (the single source of truth of what
crosses the bus) and the Zenoh session with its authentication and access control. Used by the
core and the consoles alike; imports nothing else of ``app``."""
