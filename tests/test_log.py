"""Progress lines of long loops (`headfit.log.Progress`)."""

from __future__ import annotations

import logging

from headfit.core.log import Progress


def test_progress_logs_done_total_and_the_end(caplog):
    caplog.set_level(logging.INFO, logger="headfit")
    p = Progress("dense: depth maps", 3, every_s=3600)
    for _ in range(3):
        p.step()
    # only the last step: the interval has not passed before it
    assert [r.getMessage().rsplit(",", 1)[0] for r in caplog.records] == ["dense: depth maps: 3/3"]
    caplog.clear()
    p = Progress("silhouettes", 2, every_s=0)
    p.step()
    p.step()
    assert [r.getMessage().rsplit(",", 1)[0] for r in caplog.records] == [
        "silhouettes: 1/2",
        "silhouettes: 2/2",
    ]
    assert caplog.records[0].getMessage().endswith(" s")
