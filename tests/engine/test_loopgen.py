"""engine/loopgen.py's Cells: which buffer cells a loop's lines read and write, and so whether
a buffer it has stepped can be stepped again for another run without filling it again."""
from engine import loopgen


def _cells(lines):
    """Cells after `lines`: ("r", row, col) reads, ("w", row, col) writes, in step order."""
    cells = loopgen.Cells(carried={2})
    for op, row, col in lines:
        if op == "r":
            cells.read(row, col)
        else:
            cells.write(row, col, "x")
    return cells


def test_a_loop_that_reads_only_cells_written_before_or_never_is_rereadable():
    # the closed loop's shape: r and r_next prefilled (cols 0, 1), y carried (written at row 2,
    # read at row 1 first from before the loop), u written then read in the same step
    cells = _cells([("r", 1, 0), ("r", 1, 2), ("r", 2, 1), ("w", 1, 3), ("r", 1, 3),
                    ("w", 2, 2), ("r", 0, 4), ("w", 1, 4)])
    assert cells.pre == ["c2 = buf[k0 + 1, 2]"]
    assert cells.rereadable()


def test_a_read_ahead_of_the_write_or_before_it_in_the_step_is_not():
    assert not _cells([("r", 2, 3), ("w", 1, 3)]).rereadable()  # a row the next step writes
    assert not _cells([("r", 1, 3), ("w", 1, 3)]).rereadable()  # this step's, before its write
    assert _cells([("w", 1, 3), ("r", 1, 3)]).rereadable()  # after it: the local
    assert _cells([("r", 0, 3), ("w", 1, 3)]).rereadable()  # the last step's
    cells = loopgen.Cells(carried={2})  # the carried column written at row 1 too
    cells.read(1, 2)
    cells.write(1, 2, "y")
    assert not cells.rereadable()
