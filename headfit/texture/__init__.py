"""headfit.texture: the texture of S_outer, the scalp map, visits compared, texture
errors against the truth.
"""
