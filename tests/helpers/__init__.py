"""Support code of the tests, no tests: scenes.py (scene builders, analytic answers, the shared
assets, tolerances, the glTF validator), gltf_builder.py (glTF files written by hand) and
gltf_roundtrip.py (the checks of a glTF round trip). Test files import from here, never from one
another or from conftest.py, which holds only fixtures."""
