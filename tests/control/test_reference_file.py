"""``Reference.from_csv`` reads through the package's one CSV reader (``safe_load.read_csv_rows``)."""

import pytest

from sindyc_ev.control.costs import Reference
from sindyc_ev.errors import DataError, MissingFileError


@pytest.mark.parametrize(
    "text, match",
    [
        ("t_s,x_m,x_m\n0,1,1\n1,2,2\n", "x_m.*more than once"),  # a duplicated column: refused
        ("\ufefft_s,x_m\n0,1\n1,2\n", None),  # a byte-order mark is dropped
        ("t_s,x_m\n0,1\n\n1,2\n", None),  # a blank row is skipped
        ("t_s,x_m\n0,1\n1,inf\n", "finite"),
        ("t_s,x_m\n", "no data rows"),
    ],
)
def test_reference_files_as_every_csv_of_the_package(tmp_path, text, match):
    path = tmp_path / "ref.csv"
    path.write_text(text, encoding="utf-8")
    if match is None:
        ref = Reference.from_csv(path)
        assert list(ref.values) == ["x_m"] and ref.time_s.tolist() == [0.0, 1.0]
    else:
        with pytest.raises(DataError, match=match):
            Reference.from_csv(path)


def test_a_bad_number_names_its_line(tmp_path):
    path = tmp_path / "ref.csv"
    path.write_text("t_s,x_m\n0,1\n\n2,abc\n")
    with pytest.raises(DataError, match=r"ref.csv, line 4: 'x_m' = 'abc' is not a number"):
        Reference.from_csv(path)


def test_a_folder_or_a_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(MissingFileError):
        Reference.from_csv(tmp_path / "nope.csv")
    with pytest.raises(MissingFileError, match="is a folder, not a reference file"):
        Reference.from_csv(tmp_path)
