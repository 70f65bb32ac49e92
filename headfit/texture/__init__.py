"""headfit.texture: the texture of S_final, the scalp map, visits compared, texture
errors against the truth.
"""
