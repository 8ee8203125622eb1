"""docs/parameters.md lists exactly the parameters the nodes declare (regenerate with tools/)."""
import importlib.util

from conftest import REPO_ROOT


def _load_tool():
    spec = importlib.util.spec_from_file_location(
        'list_parameters', REPO_ROOT / 'tools' / 'list_parameters.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_parameters_document_matches_the_nodes():
    tool = _load_tool()
    assert tool.DOC_PATH.read_text() == tool.render(), (
        'docs/parameters.md is out of date: run python tools/list_parameters.py')
