"""The trial file (HDF5, schema ``exo-trial/1``): its layout, the writer and the reader."""
