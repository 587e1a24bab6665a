"""exo-cli: experiment and data-analysis toolkit for the spine-inspired continuum soft back exoskeleton.

The package layout follows the data flow: ``protocol`` (what to run), ``control`` (virtual impedance
and PID force loop), ``plant`` (the simulated plant; ``rig`` drives the real one), ``safety``
(the plant-independent supervisor), ``trial`` (the HDF5 file format), ``analysis`` (the metrics),
``figures`` (the paper's figures), ``models`` (kinematics, kinetics, biomechanics) and ``cli``.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("exo-cli")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
