//! [`History`]: the last Detects, in memory, for the commissioning page.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, PoisonError};

use super::view::{DetectSummary, DetectView, Verdict};

/// The last `capacity` Detects, newest last; ids count up from 1 and are never reused.
#[derive(Debug)]
pub struct History {
    capacity: usize,
    inner: Mutex<Inner>,
}

#[derive(Debug, Default)]
struct Inner {
    next_id: u64,
    views: VecDeque<Arc<DetectView>>,
}

impl History {
    /// Keeps at most `capacity` Detects (0 keeps none: the page lists nothing).
    pub fn new(capacity: usize) -> Self {
        Self { capacity, inner: Mutex::new(Inner { next_id: 1, views: VecDeque::new() }) }
    }

    /// How many Detects are kept at most.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Records `view` under the next id (which it returns), dropping the oldest beyond the
    /// capacity. A failed Detect that repeats the newest one (same workpiece, code and
    /// message: a client retrying on a full queue) counts in that entry instead, so retries
    /// do not push the Detects worth seeing out of the history; its id is that entry's.
    pub fn push(&self, mut view: DetectView) -> u64 {
        let mut g = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
        if self.capacity == 0 {
            g.next_id += 1;
            return g.next_id - 1;
        }
        if let Some(last) = g.views.back_mut() {
            let (a, b) = (&last.summary, &view.summary);
            if a.verdict == Verdict::Error
                && b.verdict == Verdict::Error
                && (&a.workpiece, &a.code, &a.message) == (&b.workpiece, &b.code, &b.message)
            {
                let id = a.id;
                view.summary.id = id;
                view.summary.repeats = a.repeats + 1;
                *last = Arc::new(view);
                return id;
            }
        }
        let id = g.next_id;
        g.next_id += 1;
        view.summary.id = id;
        g.views.push_back(Arc::new(view));
        while g.views.len() > self.capacity {
            g.views.pop_front();
        }
        id
    }

    /// The kept Detects' summaries, newest first.
    pub fn summaries(&self) -> Vec<DetectSummary> {
        let g = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
        g.views.iter().rev().map(|v| v.summary.clone()).collect()
    }

    /// One kept Detect, by id.
    pub fn get(&self, id: u64) -> Option<Arc<DetectView>> {
        let g = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
        g.views.iter().find(|v| v.summary.id == id).cloned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::page::view::failed;

    fn view(msg: &str) -> DetectView {
        DetectView::new(failed(tonic::Code::InvalidArgument, msg.into()), Default::default(), Vec::new())
    }

    #[test]
    fn keeps_the_newest_and_never_reuses_an_id() {
        let h = History::new(2);
        assert_eq!(h.push(view("a")), 1);
        assert_eq!(h.push(view("b")), 2);
        assert_eq!(h.push(view("c")), 3);
        let s = h.summaries();
        assert_eq!(s.iter().map(|s| (s.id, s.message.as_str())).collect::<Vec<_>>(), vec![(3, "c"), (2, "b")]);
        assert!(h.get(1).is_none());
        assert_eq!(h.get(2).map(|v| v.summary.message.clone()).as_deref(), Some("b"));
        // A retried error counts in the newest entry; another outcome starts a new one.
        let h = History::new(3);
        assert_eq!(h.push(view("queue full")), 1);
        assert_eq!(h.push(view("queue full")), 1);
        assert_eq!(h.push(view("queue full")), 1);
        assert_eq!(h.push(view("bad scan")), 2);
        assert_eq!(h.push(view("queue full")), 3);
        let s = h.summaries();
        assert_eq!(s.iter().map(|s| (s.id, s.repeats)).collect::<Vec<_>>(), vec![(3, 1), (2, 1), (1, 3)]);
        let off = History::new(0);
        assert_eq!(off.push(view("a")), 1);
        assert!(off.summaries().is_empty());
    }
}
