"""What every layer uses and is not physics, lowest of all: typed YAML file loading with
errors that name the field (yaml_files) and the compiled kernels' one-source, two-scalar
machinery with its disk cache (jit). Imports nothing else of qpdrake."""
