//! The wind estimate: which of `airspeed_wind` (by its `source` field), EKF2 `wind` or
//! `wind_estimate` becomes the episode's wind, as [`crate::WindSource`] asks, and its
//! series.

use std::collections::BTreeMap;

use super::series::{all_finite, columns, Series};
use crate::source::{Log, TopicData, Values};
use crate::{ImportError, WindSource, WindSummary};

/// `windspeed_north`, `windspeed_east`, `source`: the fields read from every wind topic.
pub(super) const WIND_FIELDS: [&str; 3] = ["windspeed_north", "windspeed_east", "source"];

/// Mode of an integer-valued column (most frequent value).
fn mode(c: Values) -> Option<i64> {
    let mut counts: BTreeMap<i64, usize> = BTreeMap::new();
    for x in c.iter().filter(|x| x.is_finite()) {
        *counts.entry(x as i64).or_default() += 1;
    }
    counts
        .into_iter()
        .max_by_key(|&(v, n)| (n, -v))
        .map(|(v, _)| v)
}

/// The wind topic instance to use (`None`: zero wind) and why, as `want` asks and the
/// log allows. `auto` falls back (EKF, then airspeed sensor, then sideslip-only, then zero
/// with a warning) and the summary's `reason` names what it used; an explicit source the
/// log lacks is an [`ImportError::WindSource`] naming the source and the log.
pub(super) fn choose_wind<'a>(
    path: &std::path::Path,
    log: &'a Log,
    want: WindSource,
    warnings: &mut Vec<String>,
) -> Result<(Option<&'a TopicData>, WindSummary), ImportError> {
    let aw: Vec<(&TopicData, Option<i64>)> = log
        .instances("airspeed_wind")
        .into_iter()
        .filter(|t| {
            !t.is_empty()
                && t.column("windspeed_north").is_some()
                && t.column("windspeed_east").is_some()
        })
        .map(|t| (t, t.column("source").and_then(mode)))
        .collect();
    let avail = |topic: &str| {
        log.instances(topic).into_iter().find(|t| {
            !t.is_empty()
                && t.column("windspeed_north").is_some()
                && t.column("windspeed_east").is_some()
        })
    };
    let listing = if aw.is_empty() {
        "no airspeed_wind".to_string()
    } else {
        aw.iter()
            .map(|(t, s)| {
                format!(
                    "airspeed_wind {} source {}",
                    t.instance,
                    s.map_or("?".into(), |v| v.to_string())
                )
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    let sensor = aw
        .iter()
        .find(|(_, s)| s.is_some_and(|v| v >= 1))
        .map(|x| x.0);
    let sideslip = aw.iter().find(|(_, s)| *s == Some(0)).map(|x| x.0);
    let ekf = avail("wind").or_else(|| avail("wind_estimate"));
    let pick_aw = || -> Option<(&TopicData, &'static str)> {
        sensor
            .map(|t| (t, "airspeed_wind from the airspeed sensor (source >= 1)"))
            .or(sideslip.map(|t| (t, "airspeed_wind from sideslip fusion only (source 0)")))
            .or(aw
                .first()
                .map(|x| (x.0, "airspeed_wind (source field absent)")))
    };
    let ekf_label = |t: &TopicData| {
        if t.topic == "wind" {
            "EKF2 wind"
        } else {
            "EKF wind_estimate"
        }
    };
    let pick_auto = || -> Option<(&TopicData, &'static str)> {
        ekf.map(|t| (t, ekf_label(t))).or_else(pick_aw)
    };
    let (picked, why): (Option<(&TopicData, &str)>, String) = match want {
        WindSource::Zero => {
            return Ok((
                None,
                WindSummary {
                    topic: "none".into(),
                    instance: None,
                    source_field: None,
                    reason: "zero wind requested".into(),
                },
            ))
        }
        WindSource::Auto => (
            pick_auto(),
            "auto: EKF, then airspeed sensor, then sideslip-only".into(),
        ),
        WindSource::AirspeedWind
        | WindSource::AirspeedSensor
        | WindSource::SideslipOnly
        | WindSource::Ekf => {
            let (got, label) = match want {
                WindSource::AirspeedWind => (pick_aw(), "airspeed-wind"),
                WindSource::AirspeedSensor => (
                    sensor.map(|t| (t, "airspeed_wind from the airspeed sensor (source >= 1)")),
                    "airspeed-sensor",
                ),
                WindSource::SideslipOnly => (
                    sideslip.map(|t| (t, "airspeed_wind from sideslip fusion only (source 0)")),
                    "sideslip",
                ),
                _ => (ekf.map(|t| (t, ekf_label(t))), "ekf"),
            };
            match got {
                Some(g) => (Some(g), format!("{label} requested")),
                None => {
                    let mut available = listing.clone();
                    if let Some(t) = ekf {
                        available.push_str(&format!(", {} {}", t.topic, t.instance));
                    }
                    return Err(ImportError::WindSource {
                        path: path.into(),
                        requested: label.into(),
                        available,
                    });
                }
            }
        }
    };
    match picked {
        Some((t, what)) => {
            let src = if t.topic == "airspeed_wind" {
                t.column("source").and_then(mode)
            } else {
                None
            };
            let src = src.and_then(|v| u8::try_from(v).ok());
            Ok((
                Some(t),
                WindSummary {
                    topic: t.topic.clone(),
                    instance: Some(t.instance),
                    source_field: src,
                    reason: format!(
                        "{why}: used {what}, instance {} (available: {listing})",
                        t.instance
                    ),
                },
            ))
        }
        None => {
            warnings.push(
                "no wind topic (airspeed_wind, wind, wind_estimate) in the log: wind set to 0"
                    .into(),
            );
            Ok((
                None,
                WindSummary {
                    topic: "none".into(),
                    instance: None,
                    source_field: None,
                    reason: format!("{why}: no wind topic; zero wind"),
                },
            ))
        }
    }
}

/// The north and east wind of the chosen topic, if any.
pub(super) fn wind_series<'a>(
    log: &Log,
    td: Option<&'a TopicData>,
) -> Result<Option<Series<'a>>, ImportError> {
    Ok(match td {
        Some(td) => Some(Series::from_topic(
            td,
            &columns(log, td, &["windspeed_north", "windspeed_east"])?,
            all_finite,
        )),
        None => None,
    })
}
