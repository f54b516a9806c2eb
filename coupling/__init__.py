"""coupling: the only package that imports both :mod:`fem` and :mod:`rev`.

It maps plane-strain Voigt vectors to 3D REV strain tensors, farms the REVs (serial or
MPI) and drives whole cases from the command line.
"""
