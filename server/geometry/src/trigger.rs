//! Spray on/off events from a trigger marker (an LED on the gun that is lit while the painter
//! sprays): whether any camera saw it, frame by frame, debounced into transitions.
//!
//! Frames of all cameras are gathered into time bins (one camera frame period); a bin is "seen"
//! when any camera's frame in it detected the marker and "unseen" when frames arrived but none
//! did; bins without frames say nothing. A change of state counts only once the new state has
//! held for a minimum time (so a brief occlusion from every camera does not end a stroke, and a
//! stray green reflection does not start one), and the event is dated at the first frame of the
//! new state, so debouncing delays nothing in the recorded times.

/// How trigger frames become events.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriggerConfig {
    /// Width of a time bin, ns (a camera frame period).
    pub bin_ns: i64,
    /// "On" must hold this long before it counts, ns.
    pub min_on_ns: i64,
    /// "Off" must hold this long before it counts, ns.
    pub min_off_ns: i64,
}

impl Default for TriggerConfig {
    fn default() -> Self {
        Self {
            bin_ns: 33_333_333,
            // Two to three frames: long enough to ignore single-frame detections, short enough
            // for the 0.3 s turnarounds between a painter's strokes.
            min_on_ns: 80_000_000,
            min_off_ns: 120_000_000,
        }
    }
}

/// One camera frame: its time (aggregator clock, ns) and whether it saw the trigger marker.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriggerFrame {
    pub t_ns: i64,
    pub seen: bool,
}

/// The spray transitions `(t_ns, on)` in time order, starting from "off". Frames may come in any
/// order and from any number of cameras. A session in which no frame saw the marker has none.
pub fn trigger_events(frames: &[TriggerFrame], config: &TriggerConfig) -> Vec<(i64, bool)> {
    let mut frames = frames.to_vec();
    frames.sort_by_key(|f| f.t_ns);
    let Some(first) = frames.first() else {
        return Vec::new();
    };
    let bin_ns = config.bin_ns.max(1);
    // Runs of bins in one state: (state, time of the first frame, time of the last frame).
    let mut runs: Vec<(bool, i64, i64)> = Vec::new();
    let t0 = first.t_ns;
    let mut i = 0;
    while i < frames.len() {
        let bin = (frames[i].t_ns - t0) / bin_ns;
        let mut j = i;
        while j < frames.len() && (frames[j].t_ns - t0) / bin_ns == bin {
            j += 1;
        }
        let in_bin = &frames[i..j];
        let seen = in_bin.iter().any(|f| f.seen);
        // The new state begins at its first frame in the bin.
        let start = in_bin
            .iter()
            .find(|f| f.seen == seen)
            .map_or(frames[i].t_ns, |f| f.t_ns);
        let end = in_bin[in_bin.len() - 1].t_ns;
        match runs.last_mut() {
            Some(run) if run.0 == seen => run.2 = end,
            _ => runs.push((seen, start, end)),
        }
        i = j;
    }
    let mut events = Vec::new();
    let mut on = false;
    for (state, start, end) in runs {
        if state == on {
            continue;
        }
        let hold = if state {
            config.min_on_ns
        } else {
            config.min_off_ns
        };
        // A run's length counts its last bin in full.
        if end - start + bin_ns >= hold {
            events.push((start, state));
            on = state;
        }
    }
    events
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAME_NS: i64 = 33_333_333;

    /// Two cameras at 30 fps, offset by 11 ms, over `n` frames; `seen(camera, k)`.
    fn frames(n: i64, seen: impl Fn(usize, i64) -> bool) -> Vec<TriggerFrame> {
        let mut out = Vec::new();
        for k in 0..n {
            for cam in 0..2 {
                out.push(TriggerFrame {
                    t_ns: 1_000_000_000 + k * FRAME_NS + cam as i64 * 11_000_000,
                    seen: seen(cam, k),
                });
            }
        }
        // Cameras deliver out of step.
        out.reverse();
        out
    }

    fn check(seen: impl Fn(usize, i64) -> bool, want_frames: &[(i64, bool)]) {
        let events = trigger_events(&frames(120, seen), &TriggerConfig::default());
        let want: Vec<(i64, bool)> = want_frames
            .iter()
            .map(|&(k, on)| (1_000_000_000 + k * FRAME_NS, on))
            .collect();
        assert_eq!(events.len(), want.len(), "{events:?} vs {want:?}");
        for (got, want) in events.iter().zip(&want) {
            assert_eq!(got.1, want.1, "{events:?}");
            assert!(
                (got.0 - want.0).abs() <= 11_000_000,
                "{events:?} vs {want:?}"
            );
        }
    }

    #[test]
    fn strokes_become_on_off_pairs_dated_at_their_first_frame() {
        // Lit during frames 10..60 and 70..120.
        let lit = |k: i64| (10..60).contains(&k) || (70..120).contains(&k);
        check(|_, k| lit(k), &[(10, true), (60, false), (70, true)]);
        // One camera alone is enough.
        check(
            |cam, k| cam == 1 && lit(k),
            &[(10, true), (60, false), (70, true)],
        );
    }

    #[test]
    fn debounces_short_dropouts_and_flashes() {
        // Hidden from both cameras for two frames mid-stroke: still one stroke.
        let lit = |k: i64| (10..60).contains(&k) && !(30..32).contains(&k);
        check(|_, k| lit(k), &[(10, true), (60, false)]);
        // A single-frame reflection while off: nothing.
        check(|cam, k| cam == 0 && k == 90, &[]);
        // Never seen: no events at all, not even an "off".
        check(|_, _| false, &[]);
        // Lit from the first frame: on at the start.
        check(|_, k| k < 50, &[(0, true), (50, false)]);
    }

    #[test]
    fn frames_with_no_frames_between_keep_the_state() {
        // Nothing arrives during frames 40..50 (a network stall); the stroke continues.
        let f: Vec<TriggerFrame> = frames(120, |_, k| (10..100).contains(&k))
            .into_iter()
            .filter(|f| !(40..50).contains(&((f.t_ns - 1_000_000_000) / FRAME_NS)))
            .collect();
        let events = trigger_events(&f, &TriggerConfig::default());
        assert_eq!(events.len(), 2, "{events:?}");
        assert!(events[0].1 && !events[1].1);
    }
}
