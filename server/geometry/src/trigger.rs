//! Spray on/off events from a trigger marker (an LED on the gun that is lit while the painter
//! sprays): whether any camera saw it, frame by frame, debounced into transitions.
//!
//! Frames of all cameras are gathered into time bins (one camera frame period); a bin is "seen"
//! when any camera's frame in it detected the marker and "unseen" when frames arrived but none
//! did; bins without frames say nothing. A change of state counts only once the new state has
//! held for a minimum time (so a brief occlusion from every camera does not end a stroke, and a
//! stray green reflection does not start one), and the event is dated at the first frame of the
//! new state, so debouncing delays nothing in the recorded times. [`trigger_events`] works on a
//! whole recording; [`TriggerTracker`] is the same rule fed frame by frame, for live events.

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
///
/// Bins count from the first frame; [`trigger_events_from`] takes their origin.
pub fn trigger_events(frames: &[TriggerFrame], config: &TriggerConfig) -> Vec<(i64, bool)> {
    let Some(first) = frames.iter().map(|f| f.t_ns).min() else {
        return Vec::new();
    };
    trigger_events_from(frames, first, config)
}

/// [`trigger_events`] with bins counted from `origin_ns` (a session's start, so that a
/// [`TriggerTracker`] fed live from the same origin finds the same events); frames before it are
/// ignored. The same as feeding the frames, sorted, to a tracker and finishing it.
pub fn trigger_events_from(
    frames: &[TriggerFrame],
    origin_ns: i64,
    config: &TriggerConfig,
) -> Vec<(i64, bool)> {
    let mut frames = frames.to_vec();
    frames.sort_by_key(|f| f.t_ns);
    let mut tracker = TriggerTracker::starting_at(*config, origin_ns);
    for f in &frames {
        tracker.push(*f);
    }
    tracker.finish()
}

/// What one time bin holds: the first frame that saw the marker, the first that did not, and
/// the last frame.
#[derive(Clone, Copy, Debug)]
struct Bin {
    first_seen_ns: Option<i64>,
    first_unseen_ns: Option<i64>,
    last_ns: i64,
}

/// [`trigger_events`] as frames arrive, for a live recording: frames are pushed as they come
/// (from every camera, a little out of order), and [`advance`](Self::advance) closes the bins
/// that end at or before a time after which no more frames for them are expected, returning the
/// transitions found so far. Bins count from the origin given to
/// [`starting_at`](Self::starting_at), or from the first frame pushed; a frame that comes before
/// it or into a bin already closed is late and ignored (counted in [`late`](Self::late)). Fed
/// every frame before its bin closes, it gives exactly what [`trigger_events_from`] gives for
/// them from the same origin.
#[derive(Clone, Debug)]
pub struct TriggerTracker {
    config: TriggerConfig,
    t0_ns: Option<i64>,
    /// Bins not yet closed, by index from `t0_ns`.
    open: std::collections::BTreeMap<i64, Bin>,
    /// Bins with a smaller index are closed.
    closed_before: i64,
    /// The run of bins in one state being extended: (state, first frame, last frame).
    run: Option<(bool, i64, i64)>,
    on: bool,
    late: u64,
}

impl TriggerTracker {
    /// Bins count from the first frame pushed.
    pub fn new(config: TriggerConfig) -> Self {
        Self {
            config: TriggerConfig {
                bin_ns: config.bin_ns.max(1),
                ..config
            },
            t0_ns: None,
            open: std::collections::BTreeMap::new(),
            closed_before: 0,
            run: None,
            on: false,
            late: 0,
        }
    }

    /// Bins count from `origin_ns` (e.g. a session's start).
    pub fn starting_at(config: TriggerConfig, origin_ns: i64) -> Self {
        Self {
            t0_ns: Some(origin_ns),
            ..Self::new(config)
        }
    }

    /// The debounced state after the transitions returned so far.
    pub fn is_on(&self) -> bool {
        self.on
    }

    /// Frames ignored because they came too late for their bin.
    pub fn late(&self) -> u64 {
        self.late
    }

    /// Takes one camera frame.
    pub fn push(&mut self, frame: TriggerFrame) {
        let t0 = *self.t0_ns.get_or_insert(frame.t_ns);
        if frame.t_ns < t0 {
            self.late += 1;
            return;
        }
        let index = (frame.t_ns - t0) / self.config.bin_ns;
        if index < self.closed_before {
            self.late += 1;
            return;
        }
        let bin = self.open.entry(index).or_insert(Bin {
            first_seen_ns: None,
            first_unseen_ns: None,
            last_ns: frame.t_ns,
        });
        let first = if frame.seen {
            &mut bin.first_seen_ns
        } else {
            &mut bin.first_unseen_ns
        };
        *first = Some(first.map_or(frame.t_ns, |t| t.min(frame.t_ns)));
        bin.last_ns = bin.last_ns.max(frame.t_ns);
    }

    /// Closes every bin that ends at or before `until_ns` and returns the transitions they make.
    pub fn advance(&mut self, until_ns: i64) -> Vec<(i64, bool)> {
        let Some(t0) = self.t0_ns else {
            return Vec::new();
        };
        if until_ns < t0 {
            return Vec::new();
        }
        let before = (until_ns - t0) / self.config.bin_ns;
        self.close_before(before)
    }

    /// Closes every bin (the recording has ended) and returns the transitions they make.
    pub fn finish(&mut self) -> Vec<(i64, bool)> {
        let before = self.open.keys().next_back().map_or(0, |k| k + 1);
        self.close_before(before)
    }

    fn close_before(&mut self, before: i64) -> Vec<(i64, bool)> {
        let mut events = Vec::new();
        if before <= self.closed_before {
            return events;
        }
        self.closed_before = before;
        let keep = self.open.split_off(&before);
        let closing = std::mem::replace(&mut self.open, keep);
        for bin in closing.into_values() {
            let seen = bin.first_seen_ns.is_some();
            // The new state begins at its first frame in the bin.
            let start = if seen {
                bin.first_seen_ns
            } else {
                bin.first_unseen_ns
            }
            .unwrap_or(bin.last_ns);
            let run = match &mut self.run {
                Some(run) if run.0 == seen => {
                    run.2 = bin.last_ns;
                    *run
                }
                _ => *self.run.insert((seen, start, bin.last_ns)),
            };
            let (state, start, end) = run;
            if state == self.on {
                continue;
            }
            let hold = if state {
                self.config.min_on_ns
            } else {
                self.config.min_off_ns
            };
            // A run's length counts its last bin in full; it only grows, so the transition
            // counts as soon as it has held long enough.
            if end - start + self.config.bin_ns >= hold {
                events.push((start, state));
                self.on = state;
            }
        }
        events
    }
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

    #[test]
    fn the_tracker_fed_live_finds_what_the_batch_finds() {
        let lit =
            |k: i64| (10..60).contains(&k) && !(30..32).contains(&k) || (70..100).contains(&k);
        let mut all = frames(120, |cam, k| lit(k) && (cam == 0 || k % 3 != 0));
        // In time order but for each frame pair (cameras 11 ms apart), as they might arrive.
        all.reverse();
        for pair in all.chunks_mut(2) {
            pair.reverse();
        }
        let origin = 1_000_000_000 - 5_000_000;
        let batch = trigger_events_from(&all, origin, &TriggerConfig::default());
        assert_eq!(batch.len(), 4, "{batch:?}");
        // Against the first-frame origin: the same transitions within a bin.
        let first = trigger_events(&all, &TriggerConfig::default());
        assert_eq!(first.len(), 4);
        for (a, b) in first.iter().zip(&batch) {
            assert!(
                a.1 == b.1 && (a.0 - b.0).abs() <= FRAME_NS,
                "{first:?} {batch:?}"
            );
        }
        let mut tracker = TriggerTracker::starting_at(TriggerConfig::default(), origin);
        let mut live = Vec::new();
        for f in &all {
            tracker.push(*f);
            // Bins close 100 ms behind the newest frame.
            live.extend(tracker.advance(f.t_ns - 100_000_000));
        }
        // Every transition was found while frames were still coming.
        assert_eq!(live, batch);
        assert!(tracker.finish().is_empty());
        assert_eq!(tracker.late(), 0);
        assert!(!tracker.is_on());
        // A frame for a closed bin is late and changes nothing.
        tracker.push(TriggerFrame {
            t_ns: all[0].t_ns,
            seen: true,
        });
        assert_eq!(tracker.late(), 1);
        assert!(tracker.finish().is_empty());
    }
}
