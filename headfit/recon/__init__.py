"""headfit.recon: reconstruction: SfM, depth maps, fusion, the mesh G, its silhouettes,
imports, errors against the truth.
"""
