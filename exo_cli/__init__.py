"""exo-cli: experiment and data-analysis toolkit for the spine-inspired continuum soft back exoskeleton.

The package layout follows the data flow: ``protocol`` (what to run), ``control`` (virtual impedance
and PID force loop), ``plant`` (the simulated plant; ``rig`` drives the real one), ``safety``
(the plant-independent supervisor), ``run`` (the loop and a session), ``trial`` (the HDF5 file
format), ``stream`` (LSL), ``twin`` (the identified plant), ``analysis`` and ``emg`` (the
metrics), ``models`` (kinematics, kinetics, biomechanics), ``figures`` (the paper's figures),
``sweep`` and ``io``, ``study`` and ``cli``.

The layers, top first (``.importlinter``; tests/test_layering.py holds them; each package's
docstring says what it may import): cli; study; reproduce; figures; sweep | io; analysis : emg;
models; twin; run; control | safety | rig; stream; plant; protocol; plant_params; trial | config;
units | untrusted | resources; errors.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("exo-cli")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
