"""The paper's figures, each one small function registered by name (see :mod:`.registry`)."""
