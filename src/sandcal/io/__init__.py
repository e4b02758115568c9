"""All file reading and writing in sandcal lives in this package.

Computation modules take and return xarray objects and never see a path.
"""
