//! Sending into a bounded stage queue: blocking (offline) or dropping the oldest queued items
//! (live). Every item dropped is handed back to the caller, so every drop is counted.

use crossbeam_channel::{Receiver, Sender, TrySendError};

/// Why a send did not deliver the item.
#[derive(Debug)]
pub(super) struct Disconnected<T>(pub T);

/// Sends `item`: offline (`live == false`) blocks while the queue is full; live takes the oldest
/// queued item out and hands it to `dropped` until the new one fits. On a disconnected queue the
/// item comes back in the error, so the caller can count it too.
///
/// `dropped` sees *every* item removed: with a single producer, one removal always makes room,
/// but with a concurrent consumer the removal can find the queue already drained, and with a
/// second producer it may take several; either way nothing leaves the queue uncounted.
pub(super) fn send_or_drop_oldest<T>(
    tx: &Sender<T>,
    rx: &Receiver<T>,
    mut item: T,
    live: bool,
    mut dropped: impl FnMut(T),
) -> Result<(), Disconnected<T>> {
    if !live {
        return tx.send(item).map_err(|e| Disconnected(e.into_inner()));
    }
    loop {
        match tx.try_send(item) {
            Ok(()) => return Ok(()),
            Err(TrySendError::Disconnected(back)) => return Err(Disconnected(back)),
            Err(TrySendError::Full(back)) => {
                item = back;
                if let Ok(old) = rx.try_recv() {
                    dropped(old);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crossbeam_channel::bounded;

    #[test]
    fn live_send_drops_the_oldest_and_reports_each() {
        let (tx, rx) = bounded(2);
        let mut gone = Vec::new();
        for i in 0..5 {
            send_or_drop_oldest(&tx, &rx, i, true, |o| gone.push(o)).unwrap();
        }
        assert_eq!(gone, vec![0, 1, 2]);
        assert_eq!(rx.try_iter().collect::<Vec<_>>(), vec![3, 4]);
    }

    #[test]
    fn offline_send_never_drops_and_a_closed_queue_returns_the_item() {
        let (tx, rx) = bounded(2);
        send_or_drop_oldest(&tx, &rx, 1, false, |_: i32| panic!("no drop")).unwrap();
        let (tx2, rx2) = bounded::<i32>(1);
        drop(rx2);
        let e = send_or_drop_oldest(&tx2, &rx, 7, false, |_| {}).unwrap_err();
        assert_eq!(e.0, 7);
        // Live, disconnected: the receiver passed for dropping is another queue's, so the
        // item still comes back.
        let e = send_or_drop_oldest(&tx2, &rx, 8, true, |_| {}).unwrap_err();
        assert_eq!(e.0, 8);
        drop(tx);
    }
}
