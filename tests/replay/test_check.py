"""``--check``'s comparison (:class:`replay.check.OutputCheck`): the first divergence by (log time, topic),
and a cut log's tail, where the live outputs were lost with the cut; what a failed check says of the
code and configuration that made the live outputs (:func:`replay.check.provenance_differences`)."""

from __future__ import annotations

from replay.check import OutputCheck, provenance_differences

OBS, CTL = "/track/observation", "/control/command"


def test_identical_outputs_are_no_divergence() -> None:
    c = OutputCheck()
    for t in (10, 20):
        c.logged(t)
        c.replayed(OBS, t, t, b'{"a":1}', b'{"a":1}')
    assert c.finish(cut=False) == (None, None) and c.finish(cut=True) == (None, None)


def test_the_first_divergence_is_the_earliest_whatever_the_order_it_is_seen_in() -> None:
    c = OutputCheck()
    c.logged(30)
    c.replayed(OBS, 3, 30, b'{"a":2}', b'{"a":1}')
    c.logged(20)
    c.replayed(CTL, 2, 20, b'{"port":0.5}', b'{"port":0.25}')
    first, short = c.finish(cut=False)
    assert first is not None and (first.t_ns, first.field, first.logged, first.replayed) == (20, "port", 0.25, 0.5)
    assert short is None


def test_a_garbage_logged_output_is_a_divergence_of_its_bytes() -> None:
    c = OutputCheck()
    c.logged(5)
    c.replayed(OBS, 1, 5, b'{"a":1}', b"\xff not json")
    first, _ = c.finish(cut=False)
    assert first is not None and first.field == "<bytes>" and first.replayed == '{"a":1}'


def test_in_a_cut_log_the_tail_without_live_outputs_is_not_checked() -> None:
    c = OutputCheck()
    for t in (10, 20):
        c.logged(t)
        c.replayed(OBS, t, t, b"{}", b"{}")
    c.replayed(CTL, 20, 20, b"{}", None)  # the cut fell between frame 20's outputs
    c.replayed(OBS, 30, 30, b"{}", None)  # and before frame 30's
    assert c.finish(cut=True) == (None, 20)
    first, short = c.finish(cut=False)  # a whole log: an output the live run never wrote
    assert first is not None and (first.t_ns, first.topic, first.logged) == (20, CTL, None) and short is None


def test_in_a_cut_log_a_missing_live_output_before_the_tail_is_still_a_divergence() -> None:
    c = OutputCheck()
    c.replayed(OBS, 10, 10, b"{}", None)  # a later live output was read: this one was never written
    c.logged(20)
    c.replayed(OBS, 20, 20, b"{}", b"{}")
    first, short = c.finish(cut=True)
    assert first is not None and first.t_ns == 10 and short is None


LIVE = {"software_version": "0.1.0", "git_commit": "84c61a238bbd7c5ea523796cd9656e943dc71844", "config_sha256": "cec3" * 16}


def test_the_same_code_and_configuration_are_no_difference() -> None:
    assert provenance_differences(LIVE, dict(LIVE)) == []
    # a field unknown on either side (a log of an older rovlog, a source tree without git) is not one
    assert provenance_differences({"config_sha256": LIVE["config_sha256"]}, dict(LIVE, git_commit="")) == []


def test_each_difference_is_named_with_both_sides() -> None:
    replaying = {"software_version": "0.2.0", "git_commit": "29e8ca21ed7c" + "0" * 28, "config_sha256": "50e0" * 16}
    assert provenance_differences(LIVE, replaying) == [
        "rovlog 0.1.0 live, 0.2.0 replayed",
        "commit 84c61a238bbd live, 29e8ca21ed7c replayed",
        "configuration cec3cec3cec3 live, 50e050e050e0 replayed",
    ]
    # the log's own configuration, read by this version, hashing otherwise: its parameters changed since
    (why,) = provenance_differences(LIVE, dict(LIVE, config_sha256="50e0" * 16), config_from_log=True)
    assert why.startswith("configuration cec3cec3cec3 live, 50e050e050e0 replayed (the log's own")


def test_uncommitted_changes_differ_even_at_the_same_commit() -> None:
    dirty = dict(LIVE, git_commit=LIVE["git_commit"] + "-dirty")
    assert provenance_differences(dirty, dirty) == ["commit 84c61a238bbd-dirty live and replayed, with uncommitted changes"]
    assert provenance_differences(LIVE, dirty) == ["commit 84c61a238bbd live, 84c61a238bbd-dirty replayed"]
