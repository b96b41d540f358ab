//! The mission transfer protocol itself: which request message the vehicle uses, what it does with
//! an item of the wrong seq, when it re-requests and gives up on a silent client, a count beyond
//! its capacity, count 0, CLEAR_ALL, a download during an upload, a request beyond the list; and
//! fence and rally lists uploaded and downloaded field by field.

use mavlink::dialects::ardupilotmega::*;
use serde_json::{Map, Value, json};

use super::super::conv::{Conversation, Item, ItemEncoding, Result, name};
use super::super::record::*;
use super::items::{HOME_LAT, HOME_LON, item};

const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;
const FENCE: MavMissionType = MavMissionType::MAV_MISSION_TYPE_FENCE;
const RALLY: MavMissionType = MavMissionType::MAV_MISSION_TYPE_RALLY;

fn three() -> Vec<Item> {
    use MavCmd::*;
    use MavFrame::*;
    (0..3)
        .map(|i| Item {
            seq: i,
            ..item(
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0.; 4],
                HOME_LAT + 1000 * i32::from(i),
                HOME_LON,
                20.0,
            )
        })
        .collect()
}

/// One message of the protocol as a short fact: `MISSION_REQUEST 0`, `MISSION_ACK INVALID_SEQUENCE`.
fn describe(m: &MavMessage) -> Option<String> {
    Some(match m {
        MavMessage::MISSION_REQUEST(r) => format!("MISSION_REQUEST {}", r.seq),
        MavMessage::MISSION_REQUEST_INT(r) => format!("MISSION_REQUEST_INT {}", r.seq),
        MavMessage::MISSION_ACK(a) => format!(
            "MISSION_ACK {}",
            mission_result_name(Some(a.mavtype)).as_str().unwrap_or("")
        ),
        MavMessage::MISSION_COUNT(c) => format!("MISSION_COUNT {}", c.count),
        MavMessage::MISSION_ITEM_INT(i) => format!("MISSION_ITEM_INT {}", i.seq),
        MavMessage::MISSION_ITEM(i) => format!("MISSION_ITEM {}", i.seq),
        _ => return None,
    })
}

/// The protocol messages of the next `ms`, described.
fn protocol_for(c: &mut Conversation, ms: u64) -> Result<Vec<String>> {
    let until = c.now_ms() + ms;
    let mut out = Vec::new();
    while let Some((_, m)) = c.next(until)? {
        if let Some(d) = describe(&m) {
            out.push(d);
        }
    }
    // Re-requests come as often as the vehicle's timer says; the sequence is what counts.
    Ok(dedup_consecutive(&out))
}

/// Re-requests of a silent client as a few robust numbers: which seqs in which order, the first
/// resend delay, the usual resend interval and when the last request came.
fn summarise_requests(start: u64, reqs: &[(u64, u16, &'static str)]) -> Value {
    let seqs: Vec<u16> = reqs.iter().map(|r| r.1).collect();
    let kinds: Vec<&str> = reqs.iter().map(|r| r.2).collect();
    let mut gaps: Vec<u64> = reqs
        .windows(2)
        .filter(|w| w[0].1 == w[1].1)
        .map(|w| w[1].0 - w[0].0)
        .collect();
    let first_resend = gaps.first().copied();
    gaps.sort_unstable();
    json!({
        "kinds": dedup_consecutive(&kinds),
        "seqs": dedup_consecutive(&seqs),
        "first_resend_after_s": first_resend.map(secs),
        "resend_interval_s": gaps.get(gaps.len() / 2).map(|g| secs(*g)),
        "last_request_s": reqs.last().map(|r| secs_between(start, r.0)),
        "info_times_s": reqs.iter().map(|r| secs_between(start, r.0)).collect::<Vec<_>>(),
    })
}

fn request_seq(m: &MavMessage) -> Option<u16> {
    match m {
        MavMessage::MISSION_REQUEST(r) if r.mission_type == MISSION => Some(r.seq),
        MavMessage::MISSION_REQUEST_INT(r) if r.mission_type == MISSION => Some(r.seq),
        _ => None,
    }
}

/// Answers requests from `items` until the ACK; returns the ACK and what else came.
fn finish_upload(c: &mut Conversation, items: &[Item]) -> Result<(Value, Vec<String>)> {
    let mut seen = Vec::new();
    let mut until = c.now_ms() + 5000;
    while let Some((t, m)) = c.next(until)? {
        if let Some(d) = describe(&m) {
            seen.push(d);
        }
        if let Some(seq) = request_seq(&m) {
            if let Some(it) = items.get(usize::from(seq)) {
                c.send_item(it, ItemEncoding::Int)?;
            }
            until = t + 5000;
        }
        if let MavMessage::MISSION_ACK(a) = &m
            && a.mission_type == MISSION
        {
            return Ok((mission_result_name(Some(a.mavtype)), seen));
        }
    }
    Ok((json!("NO_ACK"), seen))
}

/// Lets late answers to the previous exchange (a duplicate ACK, a last re-request) arrive and be
/// ignored before the next exchange starts.
fn settle(c: &mut Conversation) -> Result<()> {
    c.idle(1000)
}

fn stored_count(c: &mut Conversation, kind: MavMissionType) -> Result<Value> {
    Ok(match c.stored_count(kind)? {
        Ok(n) => json!(n),
        Err(ack) => json!(format!("no count: {}", mission_result_name(ack))),
    })
}

/// Counts three items, then goes silent (after sending the first item it is asked for, with
/// `answer_first`): when the vehicle asks again, and how it gives the upload up.
fn silent_client(c: &mut Conversation, items: &[Item], answer_first: bool) -> Result<Value> {
    settle(c)?;
    c.send_count(MISSION, 3)?;
    let start = c.now_ms();
    let mut requests: Vec<(u64, u16, &'static str)> = Vec::new();
    let mut end = Value::Null;
    let mut answered = false;
    let mut last_request = start;
    while let Some((t, m)) = c.next((last_request + 4000).min(start + 25_000))? {
        if let Some(seq) = request_seq(&m) {
            last_request = t;
            requests.push((t, seq, name(&m)));
            if answer_first && !answered {
                answered = true;
                c.send_item(&items[0], ItemEncoding::Int)?;
            }
        }
        if let MavMessage::MISSION_ACK(a) = &m
            && a.mission_type == MISSION
        {
            end =
                json!({"t_s": secs_between(start, t), "ack": mission_result_name(Some(a.mavtype))});
            break;
        }
    }
    c.idle(500)?;
    let texts = super::boot::refusals(&c.texts_since(start));
    let after = stored_count(c, MISSION)?;
    Ok(
        json!({"requests": summarise_requests(start, &requests), "end": end, "texts": texts, "count_after": after}),
    )
}

/// A MISSION_REQUEST_LIST sent after the vehicle's first request of an upload.
fn download_during_upload(c: &mut Conversation, items: &[Item]) -> Result<Value> {
    settle(c)?;
    c.send_count(MISSION, 3)?;
    let first = c.wait_for(3000, request_seq)?;
    c.send(MavMessage::MISSION_REQUEST_LIST(
        MISSION_REQUEST_LIST_DATA {
            target_system: c.sysid,
            target_component: 1,
            mission_type: MISSION,
        },
    ))?;
    let reply = protocol_for(c, 1500)?;
    let resumed = match first {
        Some(_) => finish_upload(c, items)?,
        None => (json!("NO_ACK"), Vec::new()),
    };
    let after = stored_count(c, MISSION)?;
    Ok(
        json!({"reply": reply, "upload_then": resumed.1, "upload_ack": resumed.0, "count_after": after}),
    )
}

pub fn run(c: &mut Conversation, rec: &mut Map<String, Value>) -> Result<()> {
    c.clear_log();
    let started = c.now_ms();
    let items = three();
    c.upload(MISSION, &items, ItemEncoding::Int)?;

    // Wrong seq: answer the request for 0 with item 1.
    settle(c)?;
    c.send_count(MISSION, 3)?;
    let first = c.wait_for(3000, request_seq)?;
    c.send_item(&items[1], ItemEncoding::Int)?;
    let reply = protocol_for(c, 1500)?;
    let (ack, rest) = finish_upload(c, &items)?;
    rec.insert(
        "wrong_seq".into(),
        json!({"first_request": first, "reply_to_wrong_item": reply, "then": rest, "final_ack": ack}),
    );

    // A client that goes silent after MISSION_COUNT.
    rec.insert("silent_client".into(), silent_client(c, &items, false)?);

    // Silent after the first item: does the re-request timer restart from the item?
    c.upload(MISSION, &items, ItemEncoding::Int)?;
    rec.insert(
        "silent_after_first_item".into(),
        silent_client(c, &items, true)?,
    );

    c.upload(MISSION, &items, ItemEncoding::Int)?;
    settle(c)?;
    c.send_count(MISSION, 10_000)?;
    let reply = protocol_for(c, 1500)?;
    if reply.iter().any(|r| r.starts_with("MISSION_REQUEST")) {
        // It took the count: cancel rather than leave it waiting for 10 000 items.
        c.send(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: c.sysid,
            target_component: 1,
            mavtype: MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
            mission_type: MISSION,
            opaque_id: 0,
        }))?;
    }
    let after = stored_count(c, MISSION)?;
    rec.insert(
        "count_beyond_capacity".into(),
        json!({"reply": reply, "count_after": after}),
    );

    c.upload(MISSION, &items, ItemEncoding::Int)?;
    settle(c)?;
    c.send_count(MISSION, 0)?;
    let reply = protocol_for(c, 1000)?;
    // ArduPlane writes its home back into slot 0 within a few seconds; read after that.
    c.idle(6000)?;
    let after = stored_count(c, MISSION)?;
    rec.insert(
        "count_zero".into(),
        json!({"reply": reply, "count_after": after}),
    );

    c.upload(MISSION, &items, ItemEncoding::Int)?;
    settle(c)?;
    let ack = c.clear_all(MISSION)?;
    c.idle(6000)?;
    let after = stored_count(c, MISSION)?;
    rec.insert(
        "clear_all".into(),
        json!({"ack": mission_result_name(ack), "count_after": after}),
    );

    // A download asked for in the middle of an upload (with a mission stored).
    c.upload(MISSION, &items, ItemEncoding::Int)?;
    rec.insert(
        "download_during_upload".into(),
        download_during_upload(c, &items)?,
    );

    // A request beyond the stored list.
    c.upload(MISSION, &items, ItemEncoding::Int)?;
    settle(c)?;
    let got = c.request_item(MISSION, 7, true)?;
    c.send_ack(MISSION)?;
    rec.insert(
        "request_beyond_count".into(),
        json!({"reply": got.as_ref().and_then(describe)}),
    );

    fence_and_rally(c, rec)?;
    c.clear_all(MISSION)?;
    rec.insert(
        "info_texts".into(),
        json!(
            c.texts_since(started)
                .iter()
                .map(|t| super::normalise_text(t))
                .collect::<Vec<_>>()
        ),
    );
    Ok(())
}

fn fence_items() -> Vec<(&'static str, Item)> {
    use MavCmd::*;
    use MavFrame::*;
    let f = MAV_FRAME_GLOBAL_INT;
    let (la, lo) = (HOME_LAT, HOME_LON);
    let mut v = Vec::new();
    for (dx, dy) in [
        (-40000, -40000),
        (40000, -40000),
        (40000, 40000),
        (-40000, 40000),
    ] {
        v.push((
            "inclusion polygon vertex",
            item(
                MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                f,
                [4.0, 0., 0., 0.],
                la + dx,
                lo + dy,
                0.0,
            ),
        ));
    }
    for (dx, dy) in [(10000, 10000), (15000, 10000), (12000, 15000)] {
        v.push((
            "exclusion polygon vertex",
            item(
                MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
                f,
                [3.0, 0., 0., 0.],
                la + dx,
                lo + dy,
                0.0,
            ),
        ));
    }
    v.push((
        "inclusion circle",
        item(
            MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
            f,
            [800.0, 0., 0., 0.],
            la,
            lo,
            0.0,
        ),
    ));
    v.push((
        "exclusion circle",
        item(
            MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
            f,
            [30.5, 0., 0., 0.],
            la - 20000,
            lo - 20000,
            0.0,
        ),
    ));
    v.push((
        "return point",
        item(
            MAV_CMD_NAV_FENCE_RETURN_POINT,
            f,
            [0.; 4],
            la + 100,
            lo + 100,
            30.0,
        ),
    ));
    v
}

fn list_round_trip(
    c: &mut Conversation,
    kind: MavMissionType,
    list: &[(&'static str, Item)],
) -> Result<Value> {
    let items: Vec<Item> = list
        .iter()
        .enumerate()
        .map(|(i, (_, it))| Item {
            seq: i as u16,
            mission_type: kind,
            ..*it
        })
        .collect();
    let up = c.upload(kind, &items, ItemEncoding::Int)?;
    let down = c.download(kind)?;
    Ok(match down {
        Ok(got) => json!({
            "upload_ack": mission_result_name(up.ack),
            "request_kinds": up.request_kinds,
            "count": got.len(),
            "items": list.iter().enumerate().map(|(i, (what, sent))| json!({
                "what": what,
                "sent": item_json(sent),
                "got": got.get(i).map_or(Value::Null, item_json),
            })).collect::<Vec<_>>(),
        }),
        Err(e) => json!({"upload_ack": mission_result_name(up.ack), "download_error": e}),
    })
}

fn fence_and_rally(c: &mut Conversation, rec: &mut Map<String, Value>) -> Result<()> {
    use MavCmd::*;
    use MavFrame::*;
    rec.insert("fence".into(), list_round_trip(c, FENCE, &fence_items())?);

    // A polygon that declares four vertices but sends three.
    let short: Vec<(&str, Item)> = fence_items().into_iter().take(3).collect();
    let r = list_round_trip(c, FENCE, &short)?;
    rec.insert(
        "fence_short_polygon".into(),
        json!({"upload_ack": r["upload_ack"], "count_after": stored_count(c, FENCE)?}),
    );

    let rally = vec![
        (
            "rally point",
            item(
                MAV_CMD_NAV_RALLY_POINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0.; 4],
                HOME_LAT + 3000,
                HOME_LON + 3000,
                40.0,
            ),
        ),
        (
            "rally point",
            item(
                MAV_CMD_NAV_RALLY_POINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                [0.; 4],
                HOME_LAT - 3000,
                HOME_LON - 2000,
                45.5,
            ),
        ),
    ];
    rec.insert("rally".into(), list_round_trip(c, RALLY, &rally)?);

    // The float frames and the absolute one: PX4's RTL reads a rally point
    // only in frame 0 or 3, so what each autopilot keeps of the frame.
    let rally_frames = vec![
        (
            "rally point, relative",
            item(
                MAV_CMD_NAV_RALLY_POINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT,
                [0.; 4],
                HOME_LAT + 3000,
                HOME_LON - 3000,
                35.0,
            ),
        ),
        (
            "rally point, absolute",
            item(
                MAV_CMD_NAV_RALLY_POINT,
                MAV_FRAME_GLOBAL,
                [0.; 4],
                HOME_LAT - 3000,
                HOME_LON + 3000,
                620.0,
            ),
        ),
        (
            "rally point, absolute int",
            item(
                MAV_CMD_NAV_RALLY_POINT,
                MAV_FRAME_GLOBAL_INT,
                [0.; 4],
                HOME_LAT - 3000,
                HOME_LON - 3000,
                625.0,
            ),
        ),
    ];
    rec.insert(
        "rally_frames".into(),
        list_round_trip(c, RALLY, &rally_frames)?,
    );

    let fence_clear = c.clear_all(FENCE)?;
    let rally_clear = c.clear_all(RALLY)?;
    rec.insert(
        "fence_rally_clear".into(),
        json!({
            "fence_ack": mission_result_name(fence_clear),
            "fence_count_after": stored_count(c, FENCE)?,
            "rally_ack": mission_result_name(rally_clear),
            "rally_count_after": stored_count(c, RALLY)?,
        }),
    );
    Ok(())
}
