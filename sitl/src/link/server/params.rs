//! The SITL's parameter service on the wire: who asked (a reply goes back to the requester's
//! address, even ticks later), how often a peer may list, and the rate limit on refusal texts.
//! What a request does to the gains is the harness's business.

use super::{send_dgram, Server};
use crate::link::{MAX_DATAGRAM, REFUSAL_TEXTS_PER_S};
use mavlink::dialects::common as mav;
use mavlink::MavHeader;
use qp_wire::codec::{self, MavMessage, ParamDecoded};
use qp_wire::gains::ParamRequest;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// One peer of the parameter service (see `Server::requesters`).
#[derive(Debug, Clone, Copy)]
pub(super) struct Requester {
    pub(super) origin: u32,
    pub(super) addr: SocketAddr,
    pub(super) header: MavHeader,
    pub(super) last_list: Option<Instant>,
}

/// Parameter requesters remembered (address, header, last list) for routing replies.
pub(super) const MAX_REQUESTERS: usize = 8;

impl Server {
    /// A `PARAM_REQUEST_LIST`, `PARAM_REQUEST_READ` or `PARAM_SET` from `src`: delivered to the
    /// harness (a list at most once per [`super::super::SitlConfig::param_list_interval`] per
    /// peer), or answered `DOES_NOT_EXIST`.
    pub(super) fn handle_param(&mut self, header: &MavHeader, m: &MavMessage, src: SocketAddr) {
        match codec::decode_param_request(m, &mut self.counters) {
            ParamDecoded::Request(request) => {
                let slot = self.requester(src, header);
                if request == ParamRequest::List {
                    let now = Instant::now();
                    let soon = |t: Option<Instant>, d: Duration| {
                        t.is_some_and(|t| now.duration_since(t) < d)
                    };
                    if soon(self.requesters[slot].last_list, self.list_interval)
                        || soon(self.last_list, self.list_interval / 10)
                    {
                        self.report.param_lists_dropped += 1;
                        return;
                    }
                    self.requesters[slot].last_list = Some(now);
                    self.last_list = Some(now);
                }
                let origin = self.requesters[slot].origin;
                self.harness.deliver_param_from(request, origin);
                self.send_param_replies();
            }
            ParamDecoded::Unknown(u) => {
                let e = codec::param_error_unknown(&u, header);
                let frame = self.enc.frame(&MavMessage::PARAM_ERROR(e));
                send_dgram(&self.socket, &frame, src, &mut self.report);
            }
            ParamDecoded::None => {}
        }
    }

    /// Send the parameter replies that have reached our side of the radio, each to the peer
    /// whose request it answers: `PARAM_ERROR` right before its `PARAM_VALUE` (so a client sees
    /// the reason first, and can pair them), packed into datagrams of at most [`MAX_DATAGRAM`]
    /// bytes.
    pub(super) fn send_param_replies(&mut self) {
        if self.harness.param_replies_waiting() == 0 {
            return;
        }
        let replies = self.harness.take_param_replies_from();
        let mut pair = Vec::with_capacity(128);
        let mut to: Option<SocketAddr> = None;
        self.param_out.clear();
        for (origin, r) in &replies {
            let Some(req) = self
                .requesters
                .iter()
                .find(|q| q.origin == *origin)
                .copied()
            else {
                self.report.param_replies_unrouted += 1;
                continue;
            };
            pair.clear();
            if let Some(e) = codec::param_error(r, &req.header) {
                self.enc.push(&mut pair, &MavMessage::PARAM_ERROR(e));
            }
            self.enc
                .push(&mut pair, &MavMessage::PARAM_VALUE(codec::param_value(r)));
            let full = self.param_out.len() + pair.len() > MAX_DATAGRAM;
            if !self.param_out.is_empty() && (full || to != Some(req.addr)) {
                if let Some(addr) = to {
                    send_dgram(&self.socket, &self.param_out, addr, &mut self.report);
                }
                self.param_out.clear();
            }
            to = Some(req.addr);
            self.param_out.extend_from_slice(&pair);
        }
        if let (Some(addr), false) = (to, self.param_out.is_empty()) {
            send_dgram(&self.socket, &self.param_out, addr, &mut self.report);
        }
        for e in replies.iter().filter_map(|(_, r)| r.error) {
            self.say_refusal(format!("param {e}"));
        }
    }

    /// The requester slot for a parameter request from `src` with `header` (new, or refreshed).
    fn requester(&mut self, src: SocketAddr, header: &MavHeader) -> usize {
        if let Some(i) = self.requesters.iter().position(|q| q.addr == src) {
            self.requesters[i].header = *header;
            return i;
        }
        if self.requesters.len() >= MAX_REQUESTERS {
            self.requesters.remove(0);
        }
        self.requesters.push(Requester {
            origin: self.next_origin,
            addr: src,
            header: *header,
            last_list: None,
        });
        self.next_origin = self.next_origin.wrapping_add(1);
        self.requesters.len() - 1
    }

    /// A refusal STATUSTEXT, at most [`REFUSAL_TEXTS_PER_S`] a second of simulated time; the
    /// rest are counted and said as one line when the second is over.
    fn say_refusal(&mut self, text: String) {
        self.roll_refusal_window();
        if self.refusals_said < REFUSAL_TEXTS_PER_S {
            self.refusals_said += 1;
            self.say(mav::MavSeverity::MAV_SEVERITY_WARNING, text);
        } else {
            self.refusals_held += 1;
            tracing::debug!(target: "sitl", "{text}");
        }
    }

    /// Start a new refusal-text second if one has passed; say what was held back.
    pub(super) fn roll_refusal_window(&mut self) {
        let now = self.harness.now_ms();
        if now < self.refusal_window_ms + 1000 {
            return;
        }
        self.refusal_window_ms = now;
        self.refusals_said = 0;
        if self.refusals_held > 0 {
            let text = format!("param: +{} more refused", self.refusals_held);
            self.report.status_texts_dropped += self.refusals_held;
            self.refusals_held = 0;
            self.refusals_said = 1;
            self.say(mav::MavSeverity::MAV_SEVERITY_WARNING, text);
        }
    }
}
