"""Helpers the tests share (none is a test module): the seed's full tank, drawn scenes, the batch stand-in reader, rendered films, the diagnosis scenarios, the browser, the report's inputs."""
