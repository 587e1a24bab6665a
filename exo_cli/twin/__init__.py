"""The digital twin (``design/digital-twin.md``): a plant identified from recorded trials, the
``exo-plant/1`` file that holds it, and the replay of a recorded trial on it."""
