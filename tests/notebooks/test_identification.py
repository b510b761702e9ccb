"""Execute notebooks/02_identification.ipynb top to bottom (small configuration)."""

from tests._helpers import notebook_outputs, notebook_text


def test_identification_notebook_runs(execute_notebook, tmp_path):
    nb = execute_notebook("02_identification.ipynb", tmp_path, timeout=120)
    outputs = notebook_text(nb)
    assert "IdentificationError" in outputs  # the raw-SI trap is demonstrated
    assert "max |surrogate - pysindy predict|" in outputs
    errors = [o for o in notebook_outputs(nb) if o.get("output_type") == "error"]
    assert not errors
