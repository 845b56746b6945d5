//! The brick allocator's invariants, checked on a read-back of its bookkeeping and page table,
//! independently of the kernels that keep them (`BrickPool::audit`).

use super::bricks::{BrickLayout, BrickState, NOT_RESIDENT, STATE_WORDS};

/// [`BrickPool::audit`] on read-back words (header and lists) and page-table texels.
pub fn audit_words(layout: &BrickLayout, words: &[u32], page: &[u32]) -> Vec<String> {
    let mut broken = Vec::new();
    if words.len() < STATE_WORDS as usize {
        return vec![format!("bookkeeping of {} words, under the header's {STATE_WORDS}", words.len())];
    }
    let st = *bytemuck::from_bytes::<BrickState>(bytemuck::cast_slice(&words[..STATE_WORDS as usize]));
    let data = &words[STATE_WORDS as usize..];
    let (cap, count) = (layout.capacity, layout.brick_count());
    if st.capacity != cap || st.brick_count != count {
        broken
            .push(format!("header says {} slots / {} bricks, the layout {cap} / {count}", st.capacity, st.brick_count));
        return broken;
    }
    let ends = [
        (st.off_resident as usize).saturating_add(cap as usize),
        (st.off_slot_brick as usize).saturating_add(cap as usize),
        cap as usize,
    ];
    if ends.iter().any(|&e| e > data.len()) || page.len() < count as usize {
        broken.push(format!(
            "the header's lists end past the {} data words, or the page table has {} of {count} entries",
            data.len(),
            page.len()
        ));
        return broken;
    }
    if st.free_count as u64 + st.resident as u64 != cap as u64 {
        broken.push(format!("free {} + resident {} != capacity {cap}", st.free_count, st.resident));
    }
    if st.free_count > cap || st.resident > cap {
        broken.push(format!("free {} or resident {} over capacity {cap}", st.free_count, st.resident));
        return broken;
    }
    // Who holds each slot: the free stack or one resident brick.
    let mut holder: Vec<Option<String>> = vec![None; cap as usize];
    let mut claim = |slot: u32, who: String, broken: &mut Vec<String>| {
        if slot >= cap {
            broken.push(format!("{who} names slot {slot}, outside the pool of {cap}"));
        } else if let Some(prev) = &holder[slot as usize] {
            broken.push(format!("slot {slot} held twice: by {prev} and by {who}"));
        } else {
            holder[slot as usize] = Some(who);
        }
    };
    for i in 0..st.free_count as usize {
        claim(data[i], format!("free stack entry {i}"), &mut broken);
    }
    let mut listed = vec![false; count as usize];
    for i in 0..st.resident as usize {
        let b = data[(st.off_resident as usize) + i];
        if b >= count {
            broken.push(format!("resident entry {i} names brick {b}, outside the {count} bricks"));
            continue;
        }
        if std::mem::replace(&mut listed[b as usize], true) {
            broken.push(format!("brick {b} listed resident twice"));
            continue;
        }
        let slot = page[b as usize];
        if slot == NOT_RESIDENT {
            broken.push(format!("resident brick {b} has no page entry"));
            continue;
        }
        claim(slot, format!("brick {b}"), &mut broken);
        if slot < cap && data[st.off_slot_brick as usize + slot as usize] != b {
            let back = data[st.off_slot_brick as usize + slot as usize];
            broken.push(format!("page[{b}] = slot {slot}, but slot {slot} maps back to brick {back}"));
        }
    }
    for (b, &slot) in page.iter().enumerate().take(count as usize) {
        if slot != NOT_RESIDENT && !listed[b] {
            broken.push(format!("page[{b}] = slot {slot}, but brick {b} is not in the resident list"));
        }
    }
    if (st.allocated as u64).checked_sub(st.released as u64) != Some(st.resident as u64) {
        broken.push(format!("allocated {} - released {} != resident {}", st.allocated, st.released, st.resident));
    }
    if st.resident > st.peak || st.peak > cap {
        broken.push(format!("resident {} <= peak {} <= capacity {cap} fails", st.resident, st.peak));
    }
    broken
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::UVec3;

    /// The audit on hand-made bookkeeping: a sound pool with two resident bricks, then each
    /// invariant broken on its own.
    #[test]
    fn the_audit_names_each_broken_invariant() {
        let l =
            BrickLayout::new(UVec3::new(16, 16, 8), 8, 4, None, super::super::bricks::PoolLimits::LAVAPIPE).unwrap();
        assert_eq!((l.capacity, l.brick_count()), (4, 4));
        let st = BrickState {
            capacity: 4,
            free_count: 2,
            resident: 2,
            peak: 3,
            allocated: 3,
            released: 1,
            brick_count: 4,
            off_resident: 4,
            off_fresh: 8,
            off_slot_brick: 12,
            off_request_flag: 16,
            off_request_list: 20,
            ..Default::default()
        };
        let mut words: Vec<u32> = bytemuck::cast_slice(bytemuck::bytes_of(&st)).to_vec();
        // free stack [3, 1]; resident bricks [2, 0] in slots 0 and 2; slot -> brick.
        let mut data = vec![0u32; 24];
        data[..2].copy_from_slice(&[3, 1]);
        data[4..6].copy_from_slice(&[2, 0]);
        data[12..16].copy_from_slice(&[2, 9, 0, 9]);
        words.extend(&data);
        let page = vec![2, NOT_RESIDENT, 0, NOT_RESIDENT];
        assert_eq!(audit_words(&l, &words, &page), Vec::<String>::new());
        let h = STATE_WORDS as usize;
        let broken = |w: &[u32], p: &[u32]| audit_words(&l, w, p).join("; ");
        let mut w = words.clone();
        w[h] = 2; // a free slot that brick 0 holds
        assert!(broken(&w, &page).contains("slot 2 held twice"), "{}", broken(&w, &page));
        let mut p = page.clone();
        p[3] = 3; // a page entry for a brick not listed resident
        assert!(broken(&words, &p).contains("brick 3 is not in the resident list"));
        let mut w = words.clone();
        w[h + 14] = 1; // slot 2 maps back to the wrong brick
        assert!(broken(&w, &page).contains("slot 2 maps back to brick 1"));
        let mut w = words.clone();
        w[1] = 1; // free_count
        assert!(broken(&w, &page).contains("free 1 + resident 2 != capacity 4"));
        let mut w = words.clone();
        w[std::mem::offset_of!(BrickState, released) / 4] = 0;
        assert!(broken(&w, &page).contains("allocated 3 - released 0 != resident 2"));
        let mut w = words.clone();
        w[std::mem::offset_of!(BrickState, off_slot_brick) / 4] = 1 << 30; // a corrupted offset
        assert!(broken(&w, &page).contains("end past the"), "{}", broken(&w, &page));
    }
}
