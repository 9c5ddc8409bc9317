//! The batching state: which queued requests go into the next model call. Plain code with no
//! async and no clock of its own (callers pass `now`), so it is unit-tested directly; the
//! async loop in `engine.rs` only moves requests in and batches out.
//!
//! Rules:
//! * A batch is ready when the model is idle and either the queued plans reach
//!   `max_batch_plans`, or the oldest request has waited `max_delay` (0 = at once).
//! * A batch takes requests in arrival order while their plans fit in `max_batch_plans`; a
//!   request larger than the bound runs alone (it is never refused for that reason).
//! * Requests whose deadline has passed or whose client has gone away are taken out before
//!   anything is computed, and reported so the caller can answer and count them.

use std::collections::VecDeque;
use std::time::Duration;
use tokio::time::Instant;

/// What the queue needs to know about a request.
pub trait Queued {
    /// Plans it brings to the batch.
    fn plans(&self) -> usize;
    /// When it was admitted.
    fn enqueued(&self) -> Instant;
    /// The client's deadline, if it sent one.
    fn deadline(&self) -> Option<Instant>;
    /// Whether nobody waits for the answer any more (client cancelled or disconnected).
    fn abandoned(&self) -> bool;
}

/// Bounds of one model call.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchPolicy {
    /// Total plans in one model call.
    pub max_batch_plans: usize,
    /// How long the oldest request may wait for company.
    pub max_delay: Duration,
}

/// What [`BatchQueue::take`] hands out.
#[derive(Debug)]
pub struct Taken<T> {
    /// The next model call's requests, in arrival order.
    pub batch: Vec<T>,
    /// Requests whose deadline passed while queued (answer DEADLINE_EXCEEDED).
    pub expired: Vec<T>,
    /// Requests nobody waits for any more.
    pub abandoned: Vec<T>,
}

/// The requests waiting for the model, oldest first.
#[derive(Debug)]
pub struct BatchQueue<T> {
    items: VecDeque<T>,
    plans: usize,
}

impl<T> Default for BatchQueue<T> {
    fn default() -> Self {
        Self {
            items: VecDeque::new(),
            plans: 0,
        }
    }
}

impl<T: Queued> BatchQueue<T> {
    /// Adds a request at the back.
    pub fn push(&mut self, item: T) {
        self.plans += item.plans();
        self.items.push_back(item);
    }

    /// Requests waiting.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether nothing waits.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Plans waiting, all requests together.
    pub fn queued_plans(&self) -> usize {
        self.plans
    }

    /// When the next batch should start if the model is idle: `None` when empty; the oldest
    /// request's admission time when the queue already fills a batch; else that time plus
    /// `max_delay`.
    pub fn ready_at(&self, policy: &BatchPolicy) -> Option<Instant> {
        let oldest = self.items.front()?.enqueued();
        if self.plans >= policy.max_batch_plans {
            Some(oldest)
        } else {
            Some(oldest + policy.max_delay)
        }
    }

    /// Takes out the requests that are dead, then the next batch. Call it when the model is
    /// idle and `ready_at() <= now`.
    pub fn take(&mut self, now: Instant, policy: &BatchPolicy) -> Taken<T> {
        let mut taken = Taken {
            batch: Vec::new(),
            expired: Vec::new(),
            abandoned: Vec::new(),
        };
        let mut kept = VecDeque::with_capacity(self.items.len());
        for item in self.items.drain(..) {
            // Expiry first: a request whose handler gave up at its deadline is both expired
            // and abandoned, and counts as expired.
            if item.deadline().is_some_and(|d| d <= now) {
                taken.expired.push(item);
            } else if item.abandoned() {
                taken.abandoned.push(item);
            } else {
                kept.push_back(item);
            }
        }
        let mut plans = 0;
        while let Some(front) = kept.front() {
            let fits = plans + front.plans() <= policy.max_batch_plans;
            if !fits && !taken.batch.is_empty() {
                break;
            }
            plans += front.plans();
            if let Some(item) = kept.pop_front() {
                taken.batch.push(item);
            }
            if !fits {
                break; // an oversized request runs alone
            }
        }
        self.plans = kept.iter().map(Queued::plans).sum();
        self.items = kept;
        taken
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;
    use std::rc::Rc;

    #[derive(Debug)]
    struct Item {
        id: u32,
        plans: usize,
        enqueued: Instant,
        deadline: Option<Instant>,
        gone: Rc<Cell<bool>>,
    }

    impl Queued for Item {
        fn plans(&self) -> usize {
            self.plans
        }
        fn enqueued(&self) -> Instant {
            self.enqueued
        }
        fn deadline(&self) -> Option<Instant> {
            self.deadline
        }
        fn abandoned(&self) -> bool {
            self.gone.get()
        }
    }

    fn item(id: u32, plans: usize) -> Item {
        Item {
            id,
            plans,
            enqueued: Instant::now(),
            deadline: None,
            gone: Rc::new(Cell::new(false)),
        }
    }

    fn ids(items: &[Item]) -> Vec<u32> {
        items.iter().map(|i| i.id).collect()
    }

    const POLICY: BatchPolicy = BatchPolicy {
        max_batch_plans: 100,
        max_delay: Duration::from_millis(5),
    };

    #[tokio::test(start_paused = true)]
    async fn the_oldest_request_waits_at_most_the_delay() {
        let mut queue = BatchQueue::default();
        assert_eq!(queue.ready_at(&POLICY), None);
        let start = Instant::now();
        queue.push(item(1, 10));
        tokio::time::advance(Duration::from_millis(3)).await;
        queue.push(item(2, 10));
        assert_eq!(
            queue.ready_at(&POLICY),
            Some(start + Duration::from_millis(5))
        );
        tokio::time::advance(Duration::from_millis(2)).await;
        assert!(queue.ready_at(&POLICY).is_some_and(|t| t <= Instant::now()));
        let taken = queue.take(Instant::now(), &POLICY);
        assert_eq!(ids(&taken.batch), vec![1, 2]);
        assert!(queue.is_empty());
    }

    #[tokio::test(start_paused = true)]
    async fn a_full_batch_is_ready_at_once_and_the_rest_waits() {
        let mut queue = BatchQueue::default();
        for id in 0..5 {
            queue.push(item(id, 30));
        }
        assert!(queue.ready_at(&POLICY).is_some_and(|t| t <= Instant::now()));
        let taken = queue.take(Instant::now(), &POLICY);
        assert_eq!(ids(&taken.batch), vec![0, 1, 2]);
        assert_eq!(queue.len(), 2);
        assert_eq!(queue.queued_plans(), 60);
        // 60 < 100 plans left: they wait for the delay again, from the oldest's admission.
        assert!(queue.ready_at(&POLICY).is_some_and(|t| t > Instant::now()));
    }

    #[tokio::test(start_paused = true)]
    async fn zero_delay_runs_whatever_is_queued() {
        let policy = BatchPolicy {
            max_delay: Duration::ZERO,
            ..POLICY
        };
        let mut queue = BatchQueue::default();
        queue.push(item(1, 1));
        assert!(queue.ready_at(&policy).is_some_and(|t| t <= Instant::now()));
    }

    #[tokio::test(start_paused = true)]
    async fn an_oversized_request_runs_alone() {
        let mut queue = BatchQueue::default();
        queue.push(item(1, 250));
        queue.push(item(2, 10));
        let taken = queue.take(Instant::now(), &POLICY);
        assert_eq!(ids(&taken.batch), vec![1]);
        let taken = queue.take(Instant::now(), &POLICY);
        assert_eq!(ids(&taken.batch), vec![2]);
        queue.push(item(3, 10));
        queue.push(item(4, 250));
        let taken = queue.take(Instant::now(), &POLICY);
        assert_eq!(
            ids(&taken.batch),
            vec![3],
            "the big one waits for its own batch"
        );
        assert_eq!(ids(&queue.take(Instant::now(), &POLICY).batch), vec![4]);
    }

    #[tokio::test(start_paused = true)]
    async fn expired_and_abandoned_requests_are_taken_out_uncomputed() {
        let mut queue = BatchQueue::default();
        let mut late = item(1, 10);
        late.deadline = Some(Instant::now() + Duration::from_millis(2));
        let gone = item(2, 10);
        let flag = gone.gone.clone();
        queue.push(late);
        queue.push(gone);
        queue.push(item(3, 10));
        flag.set(true);
        tokio::time::advance(Duration::from_millis(5)).await;
        let taken = queue.take(Instant::now(), &POLICY);
        assert_eq!(ids(&taken.expired), vec![1]);
        assert_eq!(ids(&taken.abandoned), vec![2]);
        assert_eq!(ids(&taken.batch), vec![3]);
        assert_eq!(queue.queued_plans(), 0);
    }
}
