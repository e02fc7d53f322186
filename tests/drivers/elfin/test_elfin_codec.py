"""Elfin text codec: literal vectors, malformed input, framing across splits, reply matching, dialects."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.elfin.codec import (
    MAX_FRAME_BYTES,
    ElfinFailError,
    ElfinProtocolError,
    ElfinReplyMismatchError,
    ElfinUnknownCommandError,
    MalformedReply,
    Reply,
    ReplyFramer,
    ReplyStatus,
    Request,
    RobotState,
    expect_reply,
    format_token,
    parse_floats,
    split_frame,
)
from drivers.elfin.dialects import CurrentDialect, DialectName, LegacyDialect, make_dialect

NAMES = [
    "ReadActPos",
    "ReadRobotState",
    "ReadCurFSM",
    "WayPoint",
    "MoveL",
    "MoveRelL",
    "ReadMoveState",
    "GrpPowerOn",
    "Electrify",
    "SetOverride",
]
ACT_POS = "ReadActPos,OK," + ",".join(
    ["0", "-30", "90", "0", "90", "0", "10", "20", "185", "0", "0", "0"] + ["0"] * 12
)


# --------------------------------------------------------------------------- literal vectors


def test_requests_encode_to_the_documented_bytes():
    cur, old = CurrentDialect(), LegacyDialect(full_speed_mm_s=100.0)
    assert cur.electrify().encode() == b"Electrify,;"
    assert cur.start_master().encode() == b"StartMaster,0,;"
    assert old.start_master().encode() == b"StartMaster,;"
    assert cur.power_on().encode() == b"GrpPowerOn,0,;"
    assert cur.reset().encode() == b"GrpReset,0,;"
    assert cur.stop().encode() == b"GrpStop,0,;"
    assert cur.set_override(0.5).encode() == b"SetOverride,0,0.5,;"
    assert [r.encode() for r in cur.poll_requests()] == [
        b"ReadRobotState,0,;",
        b"ReadCurFSM,0,;",
        b"ReadActPos,0,;",
    ]
    assert [r.encode() for r in old.poll_requests()] == [
        b"ReadMoveState,0,;",
        b"ReadPcsActualPos,0,;",
        b"ReadAcsActualPos,0,;",
    ]
    (wp,) = cur.move_linear(
        (1.5, -2, 180.25, 0, 0, 90), ref_joints=(0, -30, 90, 0, 90, 0), speed_mm_s=20, acc_mm_s2=200
    )
    assert wp.encode() == (b"WayPoint,0,1.5,-2,180.25,0,0,90,0,-30,90,0,90,0,TCP,Base,20,200,0,1,0,0,0,0,0,;")
    (wj,) = cur.move_joint((0, 0, 200, 0, 0, 0), ref_joints=(0,) * 6, speed_deg_s=10, acc_deg_s2=50)
    assert wj.args[18:20] == ("0", "0")  # type 0 = joint interpolation, isJoint 0 = Cartesian target
    ov, mv = old.move_linear((0, 0, 200, 0, 0, 0), ref_joints=(), speed_mm_s=25, acc_mm_s2=500)
    assert (ov.encode(), mv.encode()) == (b"SetOverride,0,0.25,;", b"MoveL,0,0,0,200,0,0,0,;")
    _, rel = old.move_relative(2, -5.0, speed_mm_s=10, acc_mm_s2=500)
    assert rel.encode() == b"MoveRelL,0,2,0,5,;"
    assert old.move_joint_angles((1, 2, 3, 4, 5, 6)).encode() == b"MoveJ,0,1,2,3,4,5,6,;"
    assert cur.move_relative(2, -5.0, speed_mm_s=10, acc_mm_s2=500) is None  # driver sends an absolute move


def test_replies_decode_ok_fail_and_errorcmd():
    assert Reply.decode(b"ReadCurFSM,OK,33,;") == Reply("ReadCurFSM", ReplyStatus.OK, ("33",))
    assert Reply.decode(b"GrpStop,OK,;") == Reply("GrpStop", ReplyStatus.OK, ())
    assert Reply.decode(b"MoveRelL,Fail,20018,;").fail_code == 20018
    assert Reply.decode(b"MoveRelL,FAIL,20018,;") == Reply.fail("MoveRelL", 20018)  # case-insensitive
    assert Reply.decode(b"GrpStop,ok,;").status is ReplyStatus.OK
    assert Reply.decode(b"errorcmd,;").status is ReplyStatus.ERRORCMD
    assert Reply.decode(b"\r\nReadCurFSM,OK,5,;").values == ("5",)


@pytest.mark.parametrize(
    "frame",
    [
        b"ReadCurFSM,;",  # no status
        b"ReadCurFSM,Maybe,33,;",  # unknown status
        b"ReadCurFSM,Fail,abc,;",  # non-integer code
        b"ReadCurFSM,Fail,1,2,;",  # two codes
        b"ReadCurFSM,Fail,;",  # no code
        b"1Read,OK,;",  # bad name
        b",OK,;",  # empty name
        b"ReadCurFSM,OK,\xff,;",  # not ASCII
        b"ReadCurFSM,OK,33",  # no terminator
    ],
)
def test_malformed_replies_are_refused_with_a_reason(frame):
    with pytest.raises(ValueError, match=r"\S"):
        Reply.decode(frame)


def test_tokens_format_numbers_compactly_and_refuse_what_would_break_framing():
    assert [format_token(v) for v in (True, False, 7, 1.0, -0.0, 0.1234567, 1e-9, "TCP")] == [
        "1",
        "0",
        "7",
        "1",
        "0",
        "0.123457",
        "0",
        "TCP",
    ]
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError, match="non-finite"):
            format_token(bad)
    for bad in ("a,b", "a;b", "a b"):
        with pytest.raises(ValueError, match="contains"):
            format_token(bad)
    with pytest.raises(TypeError):
        format_token(object())


def test_request_decode_mirrors_encode():
    req = CurrentDialect().move_linear((1, 2, 3, 4, 5, 6), ref_joints=(0,) * 6, speed_mm_s=1, acc_mm_s2=2)[0]
    assert Request.decode(req.encode()) == req
    with pytest.raises(ValueError):
        Request.decode(b"bad name,0,;")


# --------------------------------------------------------------------------- matching


def test_expect_reply_matches_names_and_types_the_errors():
    assert expect_reply("ReadCurFSM", Reply.ok("ReadCurFSM", 33)).values == ("33",)
    with pytest.raises(
        ElfinReplyMismatchError, match="ReadCurFSM.*ReadRobotState|ReadRobotState.*ReadCurFSM"
    ):
        expect_reply("ReadCurFSM", Reply.ok("ReadRobotState", *[0] * 13))
    with pytest.raises(ElfinFailError, match="GrpPowerOn refused .* Fail code 20018") as info:
        expect_reply("GrpPowerOn", Reply.fail("GrpPowerOn", 20018), device="arm")
    assert (info.value.command, info.value.code) == ("GrpPowerOn", 20018)
    with pytest.raises(ElfinUnknownCommandError, match="WayPoint"):
        expect_reply("WayPoint", Reply.errorcmd())
    with pytest.raises(ElfinProtocolError, match="ReadActPos: malformed"):
        expect_reply("ReadActPos", MalformedReply(b"x,;", "bad"))
    # a Fail for another command is a mismatch first: never attributed to the outstanding one
    with pytest.raises(ElfinReplyMismatchError):
        expect_reply("WayPoint", Reply.fail("GrpReset", 1))


def test_every_error_message_is_one_line_naming_the_command():
    errors = [
        ElfinFailError("MoveL", 3),
        ElfinUnknownCommandError("MoveL"),
        ElfinProtocolError("MoveL", "x"),
        ElfinReplyMismatchError("MoveL", "ReadCurFSM"),
    ]
    for exc in errors:
        assert "MoveL" in str(exc) and "\n" not in str(exc)


# --------------------------------------------------------------------------- framing (property tests)

values = st.lists(
    st.one_of(
        st.integers(-(10**6), 10**6).map(str),
        st.floats(-1e4, 1e4, allow_nan=False).map(format_token),
        st.sampled_from(["TCP", "Base", "", "0"]),
    ),
    max_size=30,
)
replies = st.one_of(
    st.builds(lambda n, v: Reply(n, ReplyStatus.OK, tuple(v)), st.sampled_from(NAMES), values),
    st.builds(Reply.fail, st.sampled_from(NAMES), st.integers(-99999, 99999)),
    st.just(Reply.errorcmd()),
)


@settings(max_examples=300)
@given(st.lists(replies, min_size=1, max_size=12), st.data())
def test_framer_reassembles_any_split_of_valid_replies(batch, data):
    stream = b"".join(r.encode() for r in batch)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=20)))
    framer, out = ReplyFramer(), []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        out += framer.feed(stream[a:b])
    assert out == batch
    assert framer.pending_bytes == 0 and framer.malformed_count == 0


@given(replies)
def test_reply_round_trips(reply):
    assert Reply.decode(reply.encode()) == reply


@settings(max_examples=200)
@given(replies, st.sampled_from(NAMES))
def test_framer_output_is_rejected_for_any_other_command(reply, outstanding):
    (item,) = ReplyFramer().feed(reply.encode())
    if reply.status is ReplyStatus.ERRORCMD:
        with pytest.raises(ElfinUnknownCommandError):
            expect_reply(outstanding, item)
    elif reply.name != outstanding:
        with pytest.raises(ElfinReplyMismatchError):
            expect_reply(outstanding, item)
    elif reply.status is ReplyStatus.FAIL:
        with pytest.raises(ElfinFailError):
            expect_reply(outstanding, item)
    else:
        assert expect_reply(outstanding, item) is item


@settings(max_examples=200)
@given(st.binary(max_size=200), st.lists(replies, min_size=2, max_size=6), st.integers(1, 64))
def test_framer_resyncs_after_garbage(garbage, batch, chunk):
    stream = garbage + b"".join(r.encode() for r in batch)
    framer, out = ReplyFramer(), []
    for i in range(0, len(stream), chunk):
        out += framer.feed(stream[i : i + chunk])  # never raises, whatever the bytes
    assert out[-(len(batch) - 1) :] == batch[1:]  # the garbage can only spoil the first frame


def test_framer_drops_an_overlong_run_without_terminator_and_counts_it():
    framer = ReplyFramer()
    out = framer.feed(b"x" * (MAX_FRAME_BYTES + 10))
    assert len(out) == 1 and isinstance(out[0], MalformedReply)
    assert framer.dropped_bytes == MAX_FRAME_BYTES + 10 and framer.pending_bytes == 0
    assert framer.feed(b"GrpStop,OK,;") == [Reply.ok("GrpStop")]
    assert split_frame(b"GrpStop,OK").consumed == 0  # need more


# --------------------------------------------------------------------------- payloads and dialects


def test_current_poll_parses_pose_flags_and_fsm():
    act = Reply.decode(ACT_POS.encode() + b",;")
    state = [0] * 13

    def poll(flags, fsm):
        return CurrentDialect().parse_poll(
            [Reply.ok("ReadRobotState", *flags), Reply.ok("ReadCurFSM", fsm), act]
        )

    polled = poll(state, 33)
    assert polled.pose == (10, 20, 185, 0, 0, 0) and polled.joints_deg == (0, -30, 90, 0, 90, 0)
    assert polled.ready and not polled.idle  # waypoint_done flag is 0
    estop = list(state)
    estop[7] = 1
    polled = poll(estop, 5)
    assert polled.estop and not polled.ready
    err = poll(state, 22)
    assert err.error and not err.estop
    assert CurrentDialect.pose_index == 2 and CurrentDialect().poll_requests()[2].name == "ReadActPos"


def test_legacy_poll_maps_move_state():
    pose, joints = Reply.ok("ReadPcsActualPos", *[1.0] * 6), Reply.ok("ReadAcsActualPos", *[2.0] * 6)
    d = LegacyDialect()
    free = d.parse_poll([Reply.ok("ReadMoveState", 0), pose, joints])
    assert free.ready and free.idle and free.fsm == -1 and free.pose == (1.0,) * 6
    assert d.parse_poll([Reply.ok("ReadMoveState", 1009), pose, joints]).moving
    assert d.parse_poll([Reply.ok("ReadMoveState", 1025), pose, joints]).error
    with pytest.raises(ElfinProtocolError, match="unknown move state 7"):
        d.parse_poll([Reply.ok("ReadMoveState", 7), pose, joints])
    assert d.poll_requests()[d.pose_index].name == "ReadPcsActualPos"


def test_payload_errors_name_the_command():
    with pytest.raises(ElfinProtocolError, match="ReadActPos: expected 24 values, got 2"):
        parse_floats(Reply.ok("ReadActPos", 1, 2), 24)
    with pytest.raises(ElfinProtocolError, match="ReadCurFSM: non-numeric"):
        parse_floats(Reply("ReadCurFSM", ReplyStatus.OK, ("x",)), 1)
    with pytest.raises(ElfinProtocolError, match="ReadRobotState: expected integers"):
        RobotState.from_reply(Reply.ok("ReadRobotState", *[0.5] * 13))


def test_dialect_names_and_limits():
    assert isinstance(make_dialect("legacy"), LegacyDialect) and isinstance(
        make_dialect("current"), CurrentDialect
    )
    with pytest.raises(ValueError, match=r"dialect must be one of 'current', 'legacy', got 'hrif'"):
        DialectName("hrif")
    with pytest.raises(ValueError, match="below 1 %"):
        LegacyDialect(full_speed_mm_s=1000).move_linear((0,) * 6, ref_joints=(), speed_mm_s=1, acc_mm_s2=1)
    with pytest.raises(ValueError, match="override"):
        CurrentDialect().set_override(1.5)
