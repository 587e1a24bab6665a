"""The trial file (HDF5, schema ``exo-trial/1``): its layout, the writer and the reader.

Layer (``.importlinter``, held by tests/test_layering.py): the bottom, beside config. May
import: the foundations (errors, units, untrusted, resources) only. (One known exception, the
writer process opening the LSL outlets, is listed in ``.importlinter``.)
"""
