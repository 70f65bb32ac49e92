"""headfit.core: shared foundations: geometry, cameras, ray casting, images, mesh I/O,
atomic writes, errors, logging, reruns.
"""
