"""The predictor of reconstruction: will a plan's images build one good 3D model?

Structure from motion joins two images when they show enough of the same wall from viewpoints
and under light similar enough to match; images build one model only through a connected
graph of such pairs, and a patch is reconstructed where images of that model see it in stereo.
"""
