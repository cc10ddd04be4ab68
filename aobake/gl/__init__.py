"""Hardware (OpenGL) bake: many directional lights, one shadow map each, accumulated in UV space.

context.py is the only place a GL context is made; bake.py runs the passes; lights.py (pure
numpy) chooses the light directions; shaders/ holds the GLSL.
"""
