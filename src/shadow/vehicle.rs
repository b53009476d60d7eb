//! The protocol with the vehicle: which sender is the vehicle, our own heartbeat, the
//! stream-rate requests (MAV_CMD_SET_MESSAGE_INTERVAL, one at a time, each answered by a
//! COMMAND_ACK) and the rates measured, and the parameter list and reads that give the
//! controls mapping ([`Mixer`]).
//!
//! On a recorded `file:` link nothing is sent: the parameters are whatever the recording
//! holds, and the mapping is settled 3 s (recorded clock) after the last PARAM_VALUE.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use mavlink::{MavHeader, Message, MessageData};

use super::airframe::{Mixer, Params};
use super::display::Display;
use super::link::{Incoming, Link};
use super::summary::{Rate, RateRequest};

/// Our system id on both links.
pub const OWN_SYSID: u8 = 245;
/// Our component id.
pub const OWN_COMPID: u8 = MavComponent::MAV_COMP_ID_ONBOARD_COMPUTER as u8;

/// Messages whose rates are measured and reported, in report order.
pub const TRACKED: [(u32, &str); 7] = [
    (ATTITUDE_DATA::ID, ATTITUDE_DATA::NAME),
    (ATTITUDE_QUATERNION_DATA::ID, ATTITUDE_QUATERNION_DATA::NAME),
    (LOCAL_POSITION_NED_DATA::ID, LOCAL_POSITION_NED_DATA::NAME),
    (SERVO_OUTPUT_RAW_DATA::ID, SERVO_OUTPUT_RAW_DATA::NAME),
    (
        ACTUATOR_OUTPUT_STATUS_DATA::ID,
        ACTUATOR_OUTPUT_STATUS_DATA::NAME,
    ),
    (WIND_COV_DATA::ID, WIND_COV_DATA::NAME),
    (ODOMETRY_DATA::ID, ODOMETRY_DATA::NAME),
];

/// The stream rates requested by default, (message id, Hz): attitude, quaternion,
/// position and servo outputs at 50 Hz, WIND_COV at 10 Hz, ODOMETRY at 10 Hz (for its
/// `reset_counter`: the estimator resets the shadow splits at, as the importer does).
pub fn default_rates() -> Vec<(u32, f64)> {
    vec![
        (ATTITUDE_DATA::ID, 50.0),
        (ATTITUDE_QUATERNION_DATA::ID, 50.0),
        (LOCAL_POSITION_NED_DATA::ID, 50.0),
        (SERVO_OUTPUT_RAW_DATA::ID, 50.0),
        (WIND_COV_DATA::ID, 10.0),
        (ODOMETRY_DATA::ID, 10.0),
    ]
}

/// The rate below which a stream is too slow for a 50 Hz shadow, Hz.
fn needed_rate(id: u32) -> f64 {
    match id {
        ATTITUDE_DATA::ID | ATTITUDE_QUATERNION_DATA::ID | LOCAL_POSITION_NED_DATA::ID => 25.0,
        SERVO_OUTPUT_RAW_DATA::ID | ACTUATOR_OUTPUT_STATUS_DATA::ID => 10.0,
        WIND_COV_DATA::ID => 0.5,
        _ => 0.0,
    }
}

/// The warning about streams too slow, (id, Hz) each.
fn slow_text(slow: &[(u32, f64)]) -> String {
    let parts: Vec<String> = slow
        .iter()
        .map(|&(id, hz)| format!("{} {hz:.1} Hz (needs {} Hz)", msg_name(id), needed_rate(id)))
        .collect();
    slow_text_parts(&parts)
}

fn slow_text_parts(parts: &[String]) -> String {
    format!(
        "streams too slow for a 50 Hz shadow: {}. PX4's defaults on a ground-station (NORMAL) link are ATTITUDE 15, LOCAL_POSITION_NED 1, SERVO_OUTPUT_RAW 1, WIND_COV 0.5 Hz; WIND_COV starts only once PX4's wind estimator runs (after arming). If the rate requests were not honoured, use an ONBOARD link or raise the rates on the vehicle (`mavlink stream -r 50 -s LOCAL_POSITION_NED ...`)",
        parts.join(", ")
    )
}

/// The name of a tracked message, `?` for others.
pub fn msg_name(id: u32) -> &'static str {
    TRACKED
        .iter()
        .find(|(i, _)| *i == id)
        .map(|(_, n)| *n)
        .unwrap_or("?")
}

/// Decodes a PARAM_VALUE value: PX4 sends integer types bytewise (the float's bits are the integer).
pub fn param_value(msg: &PARAM_VALUE_DATA) -> (String, f64) {
    use MavParamType as T;
    let name = String::from_utf8_lossy(&msg.param_id[..])
        .trim_end_matches('\0')
        .to_string();
    let bits = msg.param_value.to_bits();
    let v = match msg.param_type {
        T::MAV_PARAM_TYPE_INT32 => bits as i32 as f64,
        T::MAV_PARAM_TYPE_UINT32 => bits as f64,
        T::MAV_PARAM_TYPE_INT16 => (bits as u16) as i16 as f64,
        T::MAV_PARAM_TYPE_UINT16 => (bits as u16) as f64,
        T::MAV_PARAM_TYPE_INT8 => (bits as u8) as i8 as f64,
        T::MAV_PARAM_TYPE_UINT8 => (bits as u8) as f64,
        _ => msg.param_value as f64,
    };
    (name, v)
}

/// A sender's (system, component); `None` for a 32-bit system id, which the link's decoder
/// never passes.
fn sender(h: &MavHeader) -> Option<(u8, u8)> {
    Some((u8::try_from(h.system_id).ok()?, h.component_id))
}

struct RateMeter {
    count: u64,
    window_count: u64,
    first: Option<f64>,
    last: f64,
    last_window_hz: Option<f64>,
}

/// Stream-rate requests and the rates measured on the receive clock (5 s windows).
struct Streams {
    requests: Vec<RateRequest>,
    /// The request in flight (or next due); `requests.len()` when all are answered or given up.
    next: usize,
    sent_at: Option<Instant>,
    meters: BTreeMap<u32, RateMeter>,
    window_start: Option<f64>,
    reported: bool,
    /// Receive time of the first rate window: the session's origin in warnings.
    t0: Option<f64>,
    /// Streams too slow in the latest live window: since when (s of the session) and how fast.
    slow: BTreeMap<u32, (f64, f64)>,
}

/// The vehicle's parameters and the controls mapping built from them.
struct Parameters {
    /// The values known (from the airframe file and the link).
    known: Params,
    mixer: Option<Mixer>,
    requested_at: Option<Instant>,
    last_rx: Option<f64>,
    read_rounds: u32,
}

impl Parameters {
    /// Builds the mapping once the parameters are complete, announcing it.
    fn try_mixer(&mut self, display: &mut Display) {
        if self.mixer.is_none() && self.known.complete() {
            if let Some(m) = Mixer::new(&self.known) {
                display.event(&format!(
                    "controls mapping ({} parameters): {}",
                    self.known.len(),
                    m.description
                ));
                self.mixer = Some(m);
            }
        }
    }
}

/// What was heard from one sender that is not (or not yet) the vehicle.
#[derive(Debug, Clone, Default)]
struct Seen {
    frames: u64,
    heartbeat: Option<(MavType, MavAutopilot)>,
    /// The first state message it sent, if any.
    state: Option<&'static str>,
    /// Whether its sending state messages was reported.
    warned: bool,
}

impl Seen {
    fn describe(&self, from: (u8, u8)) -> String {
        let what = match (self.state, self.heartbeat) {
            (Some(m), _) => format!("sends {m}"),
            (None, Some((t, a))) => format!("HEARTBEAT only, {t:?}/{a:?}"),
            (None, None) => "no HEARTBEAT, no state".into(),
        };
        format!(
            "system {} component {} ({what}, {} frame(s))",
            from.0, from.1, self.frames
        )
    }
}

/// The name of a state message the model needs (attitude, position, outputs), `None` for
/// any other message: the vehicle is the first sender of one of these.
fn state_message(m: &Option<MavMessage>) -> Option<&'static str> {
    match m.as_ref()? {
        MavMessage::ATTITUDE(_) => Some(ATTITUDE_DATA::NAME),
        MavMessage::ATTITUDE_QUATERNION(_) => Some(ATTITUDE_QUATERNION_DATA::NAME),
        MavMessage::LOCAL_POSITION_NED(_) => Some(LOCAL_POSITION_NED_DATA::NAME),
        MavMessage::SERVO_OUTPUT_RAW(_) => Some(SERVO_OUTPUT_RAW_DATA::NAME),
        MavMessage::ACTUATOR_OUTPUT_STATUS(_) => Some(ACTUATOR_OUTPUT_STATUS_DATA::NAME),
        _ => None,
    }
}

/// The vehicle as this session sees it, and what is asked of it.
pub struct Vehicle {
    id: Option<(u8, u8)>,
    /// `--target-system`, `--target-component`: only a matching sender can be the vehicle.
    target: (Option<u8>, Option<u8>),
    /// Every other sender heard, by (system, component).
    others: BTreeMap<(u8, u8), Seen>,
    announced: bool,
    own_seq: u8,
    last_heartbeat: Option<Instant>,
    streams: Streams,
    params: Parameters,
}

impl Vehicle {
    /// A vehicle not heard from yet. `params` come from an airframe file (or are empty);
    /// `rates` are the streams to request, (message id, Hz).
    pub fn new(mut params: Params, rates: &[(u32, f64)]) -> Vehicle {
        params.list_settled = false;
        let mixer = Mixer::new(&params);
        let requests = rates
            .iter()
            .map(|(id, hz)| RateRequest {
                message: msg_name(*id),
                interval_us: (1e6 / hz) as f32,
                tries: 0,
                result: None,
            })
            .collect();
        Vehicle {
            id: None,
            target: (None, None),
            others: BTreeMap::new(),
            announced: false,
            own_seq: 0,
            last_heartbeat: None,
            streams: Streams {
                requests,
                next: 0,
                sent_at: None,
                meters: BTreeMap::new(),
                window_start: None,
                reported: false,
                t0: None,
                slow: BTreeMap::new(),
            },
            params: Parameters {
                known: params,
                mixer,
                requested_at: None,
                last_rx: None,
                read_rounds: 0,
            },
        }
    }

    /// Only a sender with this system id (and component id, when given) can be the
    /// vehicle (`--target-system`, `--target-component`).
    pub fn with_target(mut self, system: Option<u8>, component: Option<u8>) -> Vehicle {
        self.target = (system, component);
        self
    }

    fn target_allows(&self, from: (u8, u8)) -> bool {
        self.target.0.is_none_or(|s| s == from.0) && self.target.1.is_none_or(|c| c == from.1)
    }

    fn target_text(&self) -> String {
        match self.target {
            (None, None) => String::new(),
            (Some(s), None) => format!(" (--target-system {s})"),
            (None, Some(c)) => format!(" (--target-component {c})"),
            (Some(s), Some(c)) => format!(" (--target-system {s} --target-component {c})"),
        }
    }

    /// The other senders heard, one phrase each.
    fn others_text(&self) -> String {
        if self.others.is_empty() {
            return "none".into();
        }
        self.others
            .iter()
            .map(|(k, v)| v.describe(*k))
            .collect::<Vec<_>>()
            .join("; ")
    }

    /// Notes a frame from a sender that is not the vehicle; reports, once per sender, one
    /// that sends state messages, or that appears after the vehicle was chosen.
    fn note_other(&mut self, from: (u8, u8), m: &Incoming, display: &mut Display) {
        let chosen = self.id;
        let new = !self.others.contains_key(&from);
        let seen = self.others.entry(from).or_default();
        seen.frames += 1;
        if let Some(MavMessage::HEARTBEAT(hb)) = &m.msg {
            seen.heartbeat = Some((hb.mavtype, hb.autopilot));
        }
        let state = state_message(&m.msg);
        if seen.state.is_none() {
            seen.state = state;
        }
        let Some(v) = chosen else { return };
        if let (Some(msg), false) = (state, seen.warned) {
            seen.warned = true;
            display.warn(&format!(
                "system {} component {} also sends {msg}: ignored, the shadow follows system {} component {} (choose with --target-system/--target-component)",
                from.0, from.1, v.0, v.1
            ));
        } else if new {
            let line = format!("also seen: {}", seen.describe(from));
            display.event(&line);
        }
    }

    /// Names the vehicle: the first sender (allowed by the target) of a state message.
    fn choose(&mut self, from: (u8, u8), msg: &str, link: &mut Link, display: &mut Display) {
        self.id = Some(from);
        let hb = match self.others.remove(&from).and_then(|s| s.heartbeat) {
            Some((t, a)) => format!(", {t:?}/{a:?}"),
            None => String::new(),
        };
        display.event(&format!(
            "vehicle: system {} component {}{hb}, the first sender of the state messages the model needs ({msg}){}; other senders seen: {}",
            from.0,
            from.1,
            self.target_text(),
            self.others_text()
        ));
        self.request_params(link, display);
    }

    /// At the end, when no vehicle was found: a warning naming what was heard instead.
    fn no_vehicle_warning(&self, display: &mut Display) {
        if self.id.is_some() {
            return;
        }
        let line = format!(
            "no vehicle{}: no sender of ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, SERVO_OUTPUT_RAW or ACTUATOR_OUTPUT_STATUS; senders heard: {}",
            self.target_text(),
            self.others_text()
        );
        display.warn(&line);
    }

    /// The vehicle's (system, component), once known.
    pub fn id(&self) -> Option<(u8, u8)> {
        self.id
    }

    /// The controls mapping, once the parameters allow one.
    pub fn mixer(&self) -> Option<&Mixer> {
        self.params.mixer.as_ref()
    }

    /// The mapping's description, for the summary.
    pub fn controls_mapping(&self) -> Option<String> {
        self.params.mixer.as_ref().map(|m| m.description.clone())
    }

    /// Number of parameter values known.
    pub fn params_known(&self) -> usize {
        self.params.known.len()
    }

    /// The collected parameter values (read access for `--write-airframe`).
    pub fn params(&self) -> &Params {
        &self.params.known
    }

    /// Essential parameters still missing (empty once a mapping can be built).
    pub fn params_missing(&self) -> Vec<String> {
        self.params.known.missing()
    }

    /// The rate requests and their answers, for the summary.
    pub fn rate_requests(&self) -> &[RateRequest] {
        &self.streams.requests
    }

    fn header(&mut self) -> MavHeader {
        self.own_seq = self.own_seq.wrapping_add(1);
        MavHeader {
            system_id: OWN_SYSID.into(),
            component_id: OWN_COMPID,
            sequence: self.own_seq,
        }
    }

    /// Takes note of the sender of `m`. The vehicle is the first sender (matching
    /// `--target-system` / `--target-component`, when given) of a state message the model
    /// needs: attitude, position or outputs. A HEARTBEAT alone names no vehicle, since a
    /// ground station, a companion computer or another vehicle on the link may send one
    /// first. Choosing the vehicle announces it and every other sender heard and, live,
    /// asks it for its parameters. Returns whether `m` came from the vehicle.
    pub fn accept(&mut self, m: &Incoming, link: &mut Link, display: &mut Display) -> bool {
        let Some(from) = sender(&m.header) else {
            return false;
        };
        if self.id.is_none() && self.target_allows(from) {
            if let Some(msg) = state_message(&m.msg) {
                self.choose(from, msg, link, display);
            }
        }
        if self.id != Some(from) {
            self.note_other(from, m, display);
            return false;
        }
        if let Some(MavMessage::HEARTBEAT(hb)) = &m.msg {
            if !self.announced && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID {
                self.announced = true;
                display.event(&format!(
                    "vehicle heartbeat: system {} component {} ({:?}, {:?})",
                    from.0, from.1, hb.mavtype, hb.autopilot
                ));
            }
        }
        true
    }

    fn request_params(&mut self, link: &mut Link, display: &mut Display) {
        if link.is_file() {
            return;
        }
        let Some((sys, comp)) = self.id else { return };
        let h = self.header();
        link.send(
            h,
            &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: sys,
                target_component: comp,
            }),
        );
        self.params.requested_at = Some(Instant::now());
        display.event("requested the parameter list and message intervals");
    }

    /// Counts a message of the vehicle towards its stream's rate.
    pub fn count(&mut self, msg: &MavMessage, rx: f64) {
        let id = msg.message_id();
        if TRACKED.iter().any(|(i, _)| *i == id) {
            let r = self.streams.meters.entry(id).or_insert(RateMeter {
                count: 0,
                window_count: 0,
                first: None,
                last: rx,
                last_window_hz: None,
            });
            r.count += 1;
            r.window_count += 1;
            r.first.get_or_insert(rx);
            r.last = rx;
        }
    }

    /// Takes the vehicle's answers: PARAM_VALUE (and the mapping once the parameters are
    /// in), and the COMMAND_ACK of the rate request in flight. Other messages are ignored.
    pub fn answer(&mut self, msg: &MavMessage, rx: f64, display: &mut Display) {
        match msg {
            MavMessage::PARAM_VALUE(p) => {
                let (name, v) = param_value(p);
                self.params
                    .known
                    .set_from_link(&name, v, p.param_index, p.param_count);
                self.params.last_rx = Some(rx);
                self.params.try_mixer(display);
            }
            MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                // requests go one at a time, so an ACK answers the one in flight
                let s = &mut self.streams;
                if let Some(r) = s.requests.get_mut(s.next) {
                    if r.tries > 0 && r.result.is_none() {
                        r.result = Some(format!("{:?}", a.result));
                        s.next += 1;
                        s.sent_at = None;
                        if s.next == s.requests.len() {
                            s.window_start = None; // measure rates from here
                            for r in s.meters.values_mut() {
                                r.window_count = 0;
                            }
                        }
                    }
                }
            }
            _ => {}
        }
    }

    /// Our heartbeat, at 1 Hz on a live link: sends it and returns it (to be sent on the
    /// republish link too).
    pub fn heartbeat(&mut self, link: &mut Link) -> Option<MavMessage> {
        if link.is_file()
            || self
                .last_heartbeat
                .is_some_and(|t| t.elapsed() < Duration::from_secs(1))
        {
            return None;
        }
        self.last_heartbeat = Some(Instant::now());
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        let h = self.header();
        link.send(h, &hb);
        Some(hb)
    }

    /// The requests due at `now` (receive clock). Live, once the vehicle is known: the next
    /// rate request (3 tries of 1 s each), and reads by name of the parameters missing
    /// after the list stalls for 2 s (3 rounds; then the list counts as settled, with a
    /// warning if there is still no mapping). A recording: the list settles 3 s after the
    /// last value.
    pub fn requests(&mut self, link: &mut Link, now: f64, display: &mut Display) {
        let live = !link.is_file();
        if let (true, Some((sys, comp))) = (live, self.id) {
            self.request_rate(link, sys, comp, display);
            if self.params.mixer.is_none() {
                self.read_missing_params(link, sys, comp, now, display);
            }
        }
        let p = &mut self.params;
        if !live && p.mixer.is_none() && !p.known.list_settled {
            // a recording: the list is in it or it is not
            if let Some(t) = p.last_rx {
                if now - t >= 3.0 {
                    p.known.list_settled = true;
                    p.try_mixer(display);
                }
            }
        }
    }

    fn request_rate(&mut self, link: &mut Link, sys: u8, comp: u8, display: &mut Display) {
        let s = &mut self.streams;
        let Some(r) = s.requests.get_mut(s.next) else {
            return;
        };
        if s.sent_at
            .is_some_and(|t| t.elapsed() < Duration::from_secs(1))
        {
            return;
        }
        if r.tries >= 3 {
            let line = format!(
                "rate request for {} got no COMMAND_ACK after 3 tries",
                r.message
            );
            s.next += 1;
            s.sent_at = None;
            display.warn(&line);
            return;
        }
        r.tries += 1;
        let id = TRACKED
            .iter()
            .find(|(_, n)| *n == r.message)
            .map(|(i, _)| *i)
            .unwrap_or(0);
        let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: id as f32,
            param2: r.interval_us,
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            target_system: sys,
            target_component: comp,
            confirmation: (r.tries - 1) as u8,
        });
        s.sent_at = Some(Instant::now());
        let h = self.header();
        link.send(h, &cmd);
    }

    fn read_missing_params(
        &mut self,
        link: &mut Link,
        sys: u8,
        comp: u8,
        now: f64,
        display: &mut Display,
    ) {
        let Some(t0) = self.params.requested_at else {
            return;
        };
        let stalled = t0.elapsed() >= Duration::from_secs(2)
            && self.params.last_rx.is_none_or(|t| now - t >= 2.0);
        if !stalled {
            return;
        }
        if self.params.read_rounds < 3 {
            self.params.read_rounds += 1;
            self.params.requested_at = Some(Instant::now());
            for name in self.params.known.missing() {
                if name.ends_with('n') {
                    for n in 1..=8 {
                        self.read_param(link, sys, comp, &format!("PWM_MAIN_FUNC{n}"));
                    }
                } else {
                    self.read_param(link, sys, comp, &name);
                }
            }
            if self.params.known.missing().is_empty() {
                self.params.known.list_settled = true;
                self.params.try_mixer(display);
            }
        } else if !self.params.known.list_settled {
            self.params.known.list_settled = true;
            self.params.try_mixer(display);
            if self.params.mixer.is_none() {
                display.warn(&format!(
                    "parameters {:?} did not arrive: controls cannot be normalised; pass --airframe FILE.toml",
                    self.params.known.missing()
                ));
            }
        }
    }

    fn read_param(&mut self, link: &mut Link, sys: u8, comp: u8, name: &str) {
        let h = self.header();
        let m = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: sys,
            target_component: comp,
            param_id: name.into(),
        });
        link.send(h, &m);
    }

    /// Closes a 5 s rate window at `now` (receive clock); live, the first window after all
    /// rate requests are answered is reported. `controls_source` is the message id the
    /// controls come from (the other output stream is then optional).
    pub fn rate_window(
        &mut self,
        now: f64,
        file: bool,
        controls_source: Option<u32>,
        display: &mut Display,
    ) {
        let s = &mut self.streams;
        s.t0.get_or_insert(now);
        let ws = *s.window_start.get_or_insert(now);
        if now - ws >= 5.0 {
            for r in s.meters.values_mut() {
                r.last_window_hz = Some(r.window_count as f64 / (now - ws));
                r.window_count = 0;
            }
            s.window_start = Some(now);
            let requests_done = s.next >= s.requests.len();
            if !file && requests_done && !s.meters.is_empty() {
                // the first window is reported; later ones only when a stream turns too
                // slow or recovers
                self.check_window_rates(now, controls_source, display);
            }
        }
    }

    /// At the end of a recording or of a short session: reports the mean rates over the
    /// session, when no window was reported.
    pub fn report_session_rates(
        &mut self,
        file: bool,
        controls_source: Option<u32>,
        display: &mut Display,
    ) {
        self.no_vehicle_warning(display);
        if self.streams.reported {
            self.close_slow_spells(display);
            return;
        }
        if self.streams.meters.is_empty() {
            return;
        }
        for r in self.streams.meters.values_mut() {
            let span = r.last - r.first.unwrap_or(r.last);
            r.last_window_hz = Some(if span > 0.0 {
                (r.count.saturating_sub(1)) as f64 / span
            } else {
                0.0
            });
        }
        self.report_rates(file, controls_source, display);
    }

    /// The tracked streams below their needed rate in the latest measurement, (id, Hz).
    fn slow_streams(&self, controls_source: Option<u32>) -> Vec<(u32, f64)> {
        let s = &self.streams;
        let (servo, actuator) = (SERVO_OUTPUT_RAW_DATA::ID, ACTUATOR_OUTPUT_STATUS_DATA::ID);
        TRACKED
            .iter()
            .filter_map(|&(id, _)| {
                let hz = s
                    .meters
                    .get(&id)
                    .and_then(|r| r.last_window_hz)
                    .unwrap_or(0.0);
                let optional = (id == actuator && controls_source != Some(actuator))
                    || (id == servo && controls_source == Some(actuator))
                    || (id == ATTITUDE_DATA::ID
                        && s.meters.contains_key(&ATTITUDE_QUATERNION_DATA::ID));
                (!optional && hz < 0.9 * needed_rate(id)).then_some((id, hz))
            })
            .collect()
    }

    /// A live 5 s window at `now` (receive clock): the first is reported in full; later,
    /// a stream that turns too slow is reported with the time it started, and one that
    /// recovers clears its warning (said when). Only the spells still open at the end
    /// become the summary's warnings ([`Vehicle::close_slow_spells`]).
    fn check_window_rates(
        &mut self,
        now: f64,
        controls_source: Option<u32>,
        display: &mut Display,
    ) {
        let first = !self.streams.reported;
        let slow = self.slow_streams(controls_source);
        let rel = now - self.streams.t0.unwrap_or(now);
        let newly: Vec<(u32, f64)> = slow
            .iter()
            .copied()
            .filter(|(id, _)| !self.streams.slow.contains_key(id))
            .collect();
        let cleared: Vec<u32> = self
            .streams
            .slow
            .keys()
            .copied()
            .filter(|id| !slow.iter().any(|(i, _)| i == id))
            .collect();
        if first || !newly.is_empty() || !cleared.is_empty() {
            self.report_rates_line(false, controls_source, display, false);
        }
        for id in cleared {
            if let Some((since, _)) = self.streams.slow.remove(&id) {
                let hz = self.streams.meters.get(&id).and_then(|r| r.last_window_hz);
                display.event(&format!(
                    "{} back to {:.1} Hz at {rel:.1} s of the session: its 'too slow' warning (from {since:.1} s) is cleared",
                    msg_name(id),
                    hz.unwrap_or(0.0)
                ));
            }
        }
        for &(id, hz) in &slow {
            let since = self.streams.slow.get(&id).map(|v| v.0).unwrap_or(rel);
            self.streams.slow.insert(id, (since, hz));
        }
        if !newly.is_empty() {
            display.event(&format!(
                "warning (from {rel:.1} s of the session, receive clock; cleared if the rate recovers): {}",
                slow_text(&newly)
            ));
        }
    }

    /// At the end of a live session: the slow-stream spells still open become warnings,
    /// each with the time it began; those that ended were cleared when they did.
    fn close_slow_spells(&mut self, display: &mut Display) {
        let open: Vec<(u32, f64, f64)> = self
            .streams
            .slow
            .iter()
            .map(|(id, (since, hz))| (*id, *since, *hz))
            .collect();
        let mut by_since: BTreeMap<String, Vec<(u32, f64)>> = BTreeMap::new();
        for (id, since, hz) in open {
            by_since
                .entry(format!("{since:.1}"))
                .or_default()
                .push((id, hz));
        }
        for (since, streams) in by_since {
            display.warn(&format!(
                "from {since} s of the session to its end (receive clock, last 5 s window): {}",
                slow_text(&streams)
            ));
        }
    }

    fn report_rates(&mut self, file: bool, controls_source: Option<u32>, display: &mut Display) {
        self.report_rates_line(file, controls_source, display, true);
    }

    fn report_rates_line(
        &mut self,
        file: bool,
        controls_source: Option<u32>,
        display: &mut Display,
        warn: bool,
    ) {
        let s = &mut self.streams;
        let mut parts = Vec::new();
        let mut slow = Vec::new();
        let label = if warn || file {
            "session mean"
        } else {
            "last 5 s"
        };
        s.reported = true;
        let (servo, actuator) = (SERVO_OUTPUT_RAW_DATA::ID, ACTUATOR_OUTPUT_STATUS_DATA::ID);
        for (id, name) in TRACKED {
            let hz = s
                .meters
                .get(&id)
                .and_then(|r| r.last_window_hz)
                .unwrap_or(0.0);
            parts.push(format!("{name} {hz:.1}"));
            let optional = (id == actuator && controls_source != Some(actuator))
                || (id == servo && controls_source == Some(actuator))
                || (id == ATTITUDE_DATA::ID
                    && s.meters.contains_key(&ATTITUDE_QUATERNION_DATA::ID));
            if !optional && hz < 0.9 * needed_rate(id) {
                slow.push(format!("{name} {hz:.1} Hz (needs {} Hz)", needed_rate(id)));
            }
        }
        display.event(&format!(
            "rates received ({label}, Hz): {}",
            parts.join(", ")
        ));
        if warn && !slow.is_empty() {
            display.warn(&slow_text_parts(&slow));
        }
    }

    /// After a reboot: PX4 is back at its default rates, so every rate is requested again.
    pub fn rerequest_rates(&mut self) {
        let s = &mut self.streams;
        for r in &mut s.requests {
            r.tries = 0;
            r.result = None;
        }
        s.next = 0;
        s.sent_at = None;
    }

    /// The measured rate of each tracked message received, for the summary.
    pub fn rates(&self) -> BTreeMap<&'static str, Rate> {
        TRACKED
            .iter()
            .filter_map(|(id, name)| {
                let r = self.streams.meters.get(id)?;
                let span = r.last - r.first.unwrap_or(r.last);
                Some((
                    *name,
                    Rate {
                        count: r.count,
                        mean_hz: if span > 0.0 {
                            (r.count - 1) as f64 / span
                        } else {
                            0.0
                        },
                        last_window_hz: r.last_window_hz.unwrap_or(0.0),
                    },
                ))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integer_params_are_decoded_bytewise() {
        let msg = PARAM_VALUE_DATA {
            param_value: f32::from_bits(201),
            param_count: 956,
            param_index: 3,
            param_id: "PWM_MAIN_FUNC1".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_INT32,
        };
        assert_eq!(param_value(&msg), ("PWM_MAIN_FUNC1".to_string(), 201.0));
    }

    /// Feeds 30 s (receive clock) of the state streams at 50 Hz and WIND_COV at 10 Hz
    /// while `wind(t)`, closing a rate window every 20 ms; returns the final warnings
    /// and everything shown.
    fn rate_session(wind: impl Fn(f64) -> bool) -> (Vec<String>, String) {
        let mut out = Vec::new();
        let warnings = {
            let mut display = Display::new(&mut out, false, false);
            let mut v = Vehicle::new(Params::default(), &[]);
            let state = [
                MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA::default()),
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA::default()),
                MavMessage::SERVO_OUTPUT_RAW(SERVO_OUTPUT_RAW_DATA::default()),
            ];
            for i in 0..1500 {
                let t = i as f64 * 0.02;
                for m in &state {
                    v.count(m, t);
                }
                if i % 5 == 0 && wind(t) {
                    v.count(&MavMessage::WIND_COV(WIND_COV_DATA::default()), t);
                }
                v.rate_window(t, false, Some(SERVO_OUTPUT_RAW_DATA::ID), &mut display);
            }
            v.report_session_rates(false, Some(SERVO_OUTPUT_RAW_DATA::ID), &mut display);
            display.warnings.clone()
        };
        (warnings, String::from_utf8_lossy(&out).into_owned())
    }

    #[test]
    fn stale_rate_warnings_clear_when_the_stream_recovers() {
        // WIND_COV starts at 8 s (as PX4's does at arming): warned from the first window,
        // cleared when it arrives, absent from the final warnings
        let (warnings, shown) = rate_session(|t| t >= 8.0);
        assert!(
            shown.contains("warning (from 5.0 s of the session")
                && shown.contains("WIND_COV 0.0 Hz"),
            "{shown}"
        );
        assert!(
            shown.contains("WIND_COV back to") && shown.contains("Hz at 10.0 s of the session"),
            "{shown}"
        );
        assert!(
            warnings.iter().all(|w| !w.contains("WIND_COV")),
            "a stale warning is left: {warnings:?}"
        );
        // WIND_COV stops at 17 s: the final warning says since when (the first window
        // without it, 20-25 s)
        let (warnings, _) = rate_session(|t| t < 17.0);
        assert!(
            warnings.iter().any(|w| w.starts_with("from 2")
                && w.contains(" s of the session to its end")
                && w.contains("WIND_COV 0.0 Hz")),
            "{warnings:?}"
        );
    }

    #[test]
    fn tracked_ids_are_the_mavlink_ids() {
        let ids: Vec<u32> = TRACKED.iter().map(|(i, _)| *i).collect();
        assert_eq!(ids, [30, 31, 32, 36, 375, 231, 331]);
        assert_eq!(msg_name(375), "ACTUATOR_OUTPUT_STATUS");
        assert_eq!(
            default_rates().iter().map(|(i, _)| *i).collect::<Vec<_>>(),
            [30, 31, 32, 36, 231, 331]
        );
    }
}
