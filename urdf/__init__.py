"""The robot descriptions shipped with the library, as the data package ``torch_constraints.urdf``.

``pyproject.toml`` maps this top-level folder onto ``torch_constraints.urdf`` and ships its
``*.urdf`` files as package data, so that they reach wheels and editable installs alike; this file
makes the folder a regular package, which setuptools' editable finder needs. Paths to the files:
:func:`torch_constraints.systems.urdf_path`.
"""
