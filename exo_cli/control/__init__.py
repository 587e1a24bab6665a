"""The controller: virtual impedance (paper eq. 12-14) and the PID force loop, batched.

It sees a plant only through the sensor and command arrays of :mod:`exo_cli.plant.base`."""
