//! NTP-style clock-offset estimation per node: the ping with the lowest round trip wins.

use std::collections::VecDeque;

/// One ping/pong exchange.
#[derive(Clone, Copy, Debug)]
struct Exchange {
    t_agg_sent_ns: i64,
    rtt_ns: i64,
    /// Node clock minus aggregator clock, assuming a symmetric path.
    offset_ns: i64,
}

/// Offset of a node's clock against the aggregator's, from recent exchanges.
#[derive(Clone, Debug, Default)]
pub struct ClockSync {
    exchanges: VecDeque<Exchange>,
    best: Option<Exchange>,
}

/// How far back exchanges count; older ones may reflect a drifted clock.
const WINDOW_NS: i64 = 30_000_000_000;

impl ClockSync {
    /// Folds in a pong: the ping left at `t_agg_sent_ns`, the node answered at `t_node_ns`, and
    /// the pong arrived at `t_agg_recv_ns`.
    pub fn observe(&mut self, t_agg_sent_ns: i64, t_node_ns: i64, t_agg_recv_ns: i64) {
        let rtt_ns = (t_agg_recv_ns - t_agg_sent_ns).max(0);
        let offset_ns = t_node_ns - (t_agg_sent_ns + rtt_ns / 2);
        self.exchanges.push_back(Exchange {
            t_agg_sent_ns,
            rtt_ns,
            offset_ns,
        });
        while self
            .exchanges
            .front()
            .is_some_and(|e| t_agg_recv_ns - e.t_agg_sent_ns > WINDOW_NS)
        {
            self.exchanges.pop_front();
        }
        self.best = self.exchanges.iter().copied().min_by_key(|e| e.rtt_ns);
    }

    /// Node clock minus aggregator clock, ns, once any exchange has completed.
    pub fn offset_ns(&self) -> Option<i64> {
        self.best.map(|e| e.offset_ns)
    }

    /// Round trip of the exchange the offset comes from, ns.
    pub fn rtt_ns(&self) -> Option<i64> {
        self.best.map(|e| e.rtt_ns)
    }

    /// Maps a node timestamp to aggregator time.
    pub fn to_aggregator_ns(&self, t_node_ns: i64) -> Option<i64> {
        self.offset_ns().map(|o| t_node_ns - o)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lowest_round_trip_wins() {
        let mut c = ClockSync::default();
        let offset = 137_000_000;
        // A slow, asymmetric exchange: the pong was delayed 9 ms on its way back.
        c.observe(0, 1_000_000 + offset, 10_000_000);
        // A fast one.
        c.observe(100_000_000, 100_100_000 + offset, 100_200_000);
        assert_eq!(c.rtt_ns(), Some(200_000));
        assert_eq!(c.offset_ns(), Some(offset));
        assert_eq!(c.to_aggregator_ns(offset + 5), Some(5));
    }
}
