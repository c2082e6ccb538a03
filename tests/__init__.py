"""dropfilm's tests, one folder per stage of the pipeline (docs/development.md, Tests).

The folders are packages of ``tests`` so that a test module, a helper in ``tests.helpers`` or a
function a worker process imports by name (``tests.helpers.standin:extract_film``) has one
qualified name, whichever file pytest collects first and in whichever process it is imported.
"""
