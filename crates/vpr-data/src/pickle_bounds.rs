//! Bounds on what a pickle may expand to, checked by a pass over its opcodes before decoding.
//!
//! `serde-pickle` has no limits of its own. A memo reference (`GET`) is cheap in the stream but
//! becomes a full copy of the referenced value when the stream is turned into a tree, so an
//! 80 KB file that references one list many times, and lists of such lists, expands without
//! bound; and the tree is built, converted and dropped recursively, so a file nesting lists some
//! thousands deep overflows the stack. No crate offers a bounded pickle decoder, so this module
//! replays the opcode stream the way `serde-pickle`'s machine does, with a size summary in place
//! of each value, and refuses the file before anything is allocated when
//!
//! - containers nest deeper than [`MAX_DEPTH`] (counting through memo references) or marks are
//!   open deeper than that;
//! - the bytes the decoder would materialise — every value made, every copy of a memoised value
//!   made while decoding, and the final tree with its memo references expanded — exceed
//!   [`budget`], a fixed allowance plus a multiple of the stream's length, which every honest
//!   pickle (one that spells out what it holds) stays far within;
//! - the stream mutates a memoised container after referencing it, or stores two values under
//!   one memo slot. Python's pickler does neither except for self-referencing structures, which
//!   no input of this toolkit holds; refusing them keeps the summaries exact.
//!
//! Where the stream is malformed in a way the decoder reports (a truncated argument, a stack
//! underflow, an unknown opcode), the pass stops and leaves the message to the decoder: it
//! stops exactly where the decoder would, since it pops and pushes as the decoder does.

use std::collections::HashMap;
use std::fmt;

/// The deepest nesting of containers (or open marks) a pickle may have.
pub(crate) const MAX_DEPTH: u32 = 64;

/// What one value costs the decoder besides its payload: the size of its in-memory value.
const NODE: u64 = 48;

/// The most bytes a pickle of `len` bytes may make the decoder materialise: 16 MiB plus 64
/// times its length (a value costs the decoder at most about 48 bytes twice over — the stream's
/// tree and the converted one — for each byte that spells it out).
pub(crate) fn budget(len: usize) -> u64 {
    (16 << 20) + 64 * len as u64
}

/// Why a pickle is refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Breach {
    /// Containers or marks nest deeper than [`MAX_DEPTH`].
    TooDeep,
    /// Decoding would materialise more than the budget, in bytes.
    TooLarge {
        /// The budget.
        budget: u64,
    },
    /// A memoised container is changed after a reference to it was taken.
    SharedMutation,
    /// A memo slot is written twice.
    MemoReused {
        /// The slot.
        slot: u32,
    },
}

impl fmt::Display for Breach {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Breach::TooDeep => write!(f, "nests deeper than {MAX_DEPTH} levels"),
            Breach::TooLarge { budget } => write!(
                f,
                "would expand to more than {} MiB, more than a file of this size can hold \
                 (memo references copied over and over)",
                budget >> 20
            ),
            Breach::SharedMutation => write!(f, "changes a memoised value after referencing it"),
            Breach::MemoReused { slot } => write!(f, "stores two values in memo slot {slot}"),
        }
    }
}

/// The size of a value as the decoder would hold it.
#[derive(Debug, Clone, Copy, Default)]
struct Summary {
    /// Bytes of the value itself, with memoised values inside it counted as references: what a
    /// copy made while decoding costs.
    own: u64,
    /// Bytes of the value with every memo reference inside it expanded: what the final tree
    /// costs.
    expanded: u64,
    /// Nesting depth: 0 for a scalar, 1 for a container of scalars.
    depth: u32,
}

impl Summary {
    fn scalar(payload: u64) -> Summary {
        Summary {
            own: NODE + payload,
            expanded: NODE + payload,
            depth: 0,
        }
    }
}

/// A stack slot: a value, or a reference to a memo slot (as the decoder keeps them).
#[derive(Debug, Clone, Copy)]
enum Slot {
    Value(Summary),
    Ref(u32),
}

/// A memo entry: the value's summary and whether a reference to it was taken by `GET`.
#[derive(Debug, Clone, Copy)]
struct Memo {
    summary: Summary,
    referenced: bool,
}

/// Checks `bytes` (a pickle stream) against the bounds; `Err((offset, breach))` names the byte
/// of the opcode that breaks one.
pub(crate) fn check(bytes: &[u8]) -> Result<(), (usize, Breach)> {
    let mut machine = Machine {
        bytes,
        pos: 0,
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
        materialised: 0,
        budget: budget(bytes.len()),
    };
    loop {
        let at = machine.pos;
        let step = machine.step();
        if machine.materialised > machine.budget {
            let budget = machine.budget;
            return Err((at, Breach::TooLarge { budget }));
        }
        match step {
            Ok(Step::Continue) => {}
            Ok(Step::Stop) | Err(Stop::Malformed) => return Ok(()),
            Err(Stop::Breach(breach)) => return Err((at, breach)),
        }
    }
}

/// The outcome of one opcode.
enum Step {
    Continue,
    Stop,
}

/// Why the pass ends early.
enum Stop {
    /// The stream is malformed; the decoder reports it.
    Malformed,
    /// A bound is broken.
    Breach(Breach),
}

impl From<Breach> for Stop {
    fn from(breach: Breach) -> Stop {
        Stop::Breach(breach)
    }
}

/// The opcodes' names, as Python's `pickle.py` has them.
mod op {
    pub const MARK: u8 = b'(';
    pub const STOP: u8 = b'.';
    pub const POP: u8 = b'0';
    pub const POP_MARK: u8 = b'1';
    pub const DUP: u8 = b'2';
    pub const FLOAT: u8 = b'F';
    pub const INT: u8 = b'I';
    pub const BININT: u8 = b'J';
    pub const BININT1: u8 = b'K';
    pub const LONG: u8 = b'L';
    pub const BININT2: u8 = b'M';
    pub const NONE: u8 = b'N';
    pub const STRING: u8 = b'S';
    pub const BINSTRING: u8 = b'T';
    pub const SHORT_BINSTRING: u8 = b'U';
    pub const UNICODE: u8 = b'V';
    pub const BINUNICODE: u8 = b'X';
    pub const APPEND: u8 = b'a';
    pub const DICT: u8 = b'd';
    pub const EMPTY_DICT: u8 = b'}';
    pub const APPENDS: u8 = b'e';
    pub const LIST: u8 = b'l';
    pub const EMPTY_LIST: u8 = b']';
    pub const SETITEM: u8 = b's';
    pub const TUPLE: u8 = b't';
    pub const EMPTY_TUPLE: u8 = b')';
    pub const SETITEMS: u8 = b'u';
    pub const BINFLOAT: u8 = b'G';
    pub const PUT: u8 = b'p';
    pub const BINPUT: u8 = b'q';
    pub const LONG_BINPUT: u8 = b'r';
    pub const GET: u8 = b'g';
    pub const BINGET: u8 = b'h';
    pub const LONG_BINGET: u8 = b'j';
    pub const GLOBAL: u8 = b'c';
    pub const STACK_GLOBAL: u8 = 0x93;
    pub const REDUCE: u8 = b'R';
    pub const PROTO: u8 = 0x80;
    pub const TUPLE1: u8 = 0x85;
    pub const TUPLE2: u8 = 0x86;
    pub const TUPLE3: u8 = 0x87;
    pub const NEWTRUE: u8 = 0x88;
    pub const NEWFALSE: u8 = 0x89;
    pub const LONG1: u8 = 0x8a;
    pub const LONG4: u8 = 0x8b;
    pub const BINBYTES: u8 = b'B';
    pub const SHORT_BINBYTES: u8 = b'C';
    pub const SHORT_BINUNICODE: u8 = 0x8c;
    pub const BINUNICODE8: u8 = 0x8d;
    pub const BINBYTES8: u8 = 0x8e;
    pub const EMPTY_SET: u8 = 0x8f;
    pub const ADDITEMS: u8 = 0x90;
    pub const FROZENSET: u8 = 0x91;
    pub const MEMOIZE: u8 = 0x94;
    pub const FRAME: u8 = 0x95;
    pub const INST: u8 = b'i';
    pub const OBJ: u8 = b'o';
    pub const BUILD: u8 = b'b';
    pub const NEWOBJ: u8 = 0x81;
    pub const NEWOBJ_EX: u8 = 0x92;
    pub const BYTEARRAY8: u8 = 0x96;
}

/// `serde-pickle`'s stack machine with summaries for values.
struct Machine<'a> {
    bytes: &'a [u8],
    pos: usize,
    stack: Vec<Slot>,
    /// The stack heights at each open mark.
    marks: Vec<usize>,
    memo: HashMap<u32, Memo>,
    /// Bytes materialised so far (counted cumulatively: copies made and dropped count too).
    materialised: u64,
    budget: u64,
}

impl Machine<'_> {
    /// Runs one opcode.
    fn step(&mut self) -> Result<Step, Stop> {
        use op::*;
        let code = self.take(1)?[0];
        match code {
            PROTO => drop(self.take(1)?),
            FRAME => drop(self.take(8)?),
            STOP => {
                let top = self.pop()?;
                let expanded = self.summary(top)?.expanded;
                self.materialised = self.materialised.saturating_add(expanded);
                return Ok(Step::Stop);
            }
            MARK => {
                if self.marks.len() as u32 >= MAX_DEPTH {
                    return Err(Breach::TooDeep.into());
                }
                self.marks.push(self.stack.len());
            }
            POP => {
                if self.stack.len() == self.mark_floor() {
                    self.pop_mark()?;
                } else {
                    self.pop()?;
                }
            }
            POP_MARK => drop(self.pop_mark()?),
            DUP => {
                // The decoder copies the value on top, a memoised one included.
                let top = *self.stack.last().ok_or(Stop::Malformed)?;
                let summary = self.summary(top)?;
                self.materialised += summary.own;
                self.stack.push(Slot::Value(summary));
            }
            PUT => {
                let slot = self.line_number()?;
                self.memoize(slot)?;
            }
            BINPUT => {
                let slot = u32::from(self.take(1)?[0]);
                self.memoize(slot)?;
            }
            LONG_BINPUT => {
                let slot = self.u32()?;
                self.memoize(slot)?;
            }
            MEMOIZE => {
                let slot = u32::try_from(self.memo.len()).map_err(|_| Stop::Malformed)?;
                self.memoize(slot)?;
            }
            GET => {
                let slot = self.line_number()?;
                self.get(slot)?;
            }
            BINGET => {
                let slot = u32::from(self.take(1)?[0]);
                self.get(slot)?;
            }
            LONG_BINGET => {
                let slot = self.u32()?;
                self.get(slot)?;
            }
            NONE | NEWFALSE | NEWTRUE => self.push_scalar(0),
            BININT1 => self.skip_scalar(1)?,
            BININT2 => self.skip_scalar(2)?,
            BININT => self.skip_scalar(4)?,
            BINFLOAT => self.skip_scalar(8)?,
            INT | LONG | FLOAT | STRING | UNICODE => {
                let n = self.line()?.len();
                self.push_scalar(n as u64);
            }
            LONG1 | SHORT_BINBYTES | SHORT_BINSTRING | SHORT_BINUNICODE => {
                let n = self.take(1)?[0];
                self.skip_scalar(usize::from(n))?;
            }
            LONG4 | BINSTRING => {
                let n = i32::from_le_bytes(self.array()?);
                let n = usize::try_from(n).map_err(|_| Stop::Malformed)?;
                self.skip_scalar(n)?;
            }
            BINBYTES | BINUNICODE => {
                let n = self.u32()?;
                self.skip_scalar(n as usize)?;
            }
            BINBYTES8 | BINUNICODE8 | BYTEARRAY8 => {
                let n = u64::from_le_bytes(self.array()?);
                self.skip_scalar(usize::try_from(n).map_err(|_| Stop::Malformed)?)?;
            }
            EMPTY_TUPLE | EMPTY_LIST | EMPTY_DICT | EMPTY_SET => self.push_container(&[])?,
            TUPLE1 | TUPLE2 | TUPLE3 => {
                let n = usize::from(code - TUPLE1) + 1;
                let at = self.stack.len().checked_sub(n).ok_or(Stop::Malformed)?;
                if at < self.mark_floor() {
                    return Err(Stop::Malformed);
                }
                let items = self.stack.split_off(at);
                self.push_container(&items)?;
            }
            TUPLE | LIST | DICT | FROZENSET => {
                let items = self.pop_mark()?;
                self.push_container(&items)?;
            }
            APPEND => {
                let item = self.pop()?;
                self.extend_top(&[item])?;
            }
            SETITEM => {
                let value = self.pop()?;
                let key = self.pop()?;
                self.extend_top(&[key, value])?;
            }
            APPENDS | SETITEMS | ADDITEMS => {
                let items = self.pop_mark()?;
                self.extend_top(&items)?;
            }
            GLOBAL => {
                let n = self.line()?.len() + self.line()?.len();
                self.push_scalar(n as u64);
            }
            STACK_GLOBAL => {
                for _ in 0..2 {
                    let name = self.pop()?;
                    self.resolve(name)?;
                }
                self.push_scalar(0);
            }
            REDUCE => {
                // The decoder resolves every memo reference inside the argument tuple by copying
                // the value it names (all the arguments of an unknown global, the last one of
                // `set`, `list`, `int` or `bytearray`), so a call costs the tuple expanded, and
                // its result holds those copies, not references: at most the expanded tuple.
                let args = self.pop()?;
                let args = self.resolve(args)?;
                let callable = self.pop()?;
                self.resolve(callable)?;
                self.materialised += args.expanded;
                self.stack.push(Slot::Value(Summary {
                    own: args.expanded,
                    ..args
                }));
            }
            INST | OBJ => {
                if code == INST {
                    self.line()?;
                    self.line()?;
                }
                let items = self.pop_mark()?;
                if code == OBJ {
                    self.pop()?;
                }
                self.push_container(&items)?;
            }
            NEWOBJ | BUILD => {
                let kept = self.pop()?;
                self.pop()?;
                self.stack.push(kept);
            }
            NEWOBJ_EX => {
                let kwargs = self.pop()?;
                let args = self.pop()?;
                self.pop()?;
                self.push_container(&[args, kwargs])?;
            }
            _ => return Err(Stop::Malformed),
        }
        Ok(Step::Continue)
    }

    /// The next `n` bytes of the stream.
    fn take(&mut self, n: usize) -> Result<&[u8], Stop> {
        let end = self.pos.checked_add(n).ok_or(Stop::Malformed)?;
        let bytes = self.bytes.get(self.pos..end).ok_or(Stop::Malformed)?;
        self.pos = end;
        Ok(bytes)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], Stop> {
        self.take(N)?.try_into().map_err(|_| Stop::Malformed)
    }

    fn u32(&mut self) -> Result<u32, Stop> {
        Ok(u32::from_le_bytes(self.array()?))
    }

    /// A newline-terminated argument (the decoder accepts a missing newline at the end).
    fn line(&mut self) -> Result<&[u8], Stop> {
        let rest = &self.bytes[self.pos..];
        let len = rest
            .iter()
            .position(|&b| b == b'\n')
            .map_or(rest.len(), |i| i + 1);
        self.take(len)
    }

    /// A memo slot written as decimal text.
    fn line_number(&mut self) -> Result<u32, Stop> {
        let line = self.line()?;
        let text = std::str::from_utf8(line).map_err(|_| Stop::Malformed)?;
        text.trim_end_matches(['\n', '\r'])
            .parse()
            .map_err(|_| Stop::Malformed)
    }

    /// Skips a payload of `n` bytes and pushes the scalar made from it.
    fn skip_scalar(&mut self, n: usize) -> Result<(), Stop> {
        self.take(n)?;
        self.push_scalar(n as u64);
        Ok(())
    }

    fn push_scalar(&mut self, payload: u64) {
        let summary = Summary::scalar(payload);
        self.materialised += summary.own;
        self.stack.push(Slot::Value(summary));
    }

    /// The stack height below which the innermost open mark forbids popping.
    fn mark_floor(&self) -> usize {
        self.marks.last().copied().unwrap_or(0)
    }

    fn pop(&mut self) -> Result<Slot, Stop> {
        if self.stack.len() <= self.mark_floor() {
            // The decoder keeps a separate stack per mark, so popping past one underflows.
            return Err(Stop::Malformed);
        }
        self.stack.pop().ok_or(Stop::Malformed)
    }

    fn pop_mark(&mut self) -> Result<Vec<Slot>, Stop> {
        let floor = self.marks.pop().ok_or(Stop::Malformed)?;
        Ok(self.stack.split_off(floor))
    }

    /// The summary of a slot, looking memo references up.
    fn summary(&self, slot: Slot) -> Result<Summary, Stop> {
        match slot {
            Slot::Value(summary) => Ok(summary),
            Slot::Ref(id) => self.memo.get(&id).map(|m| m.summary).ok_or(Stop::Malformed),
        }
    }

    /// A slot as the decoder resolves it while decoding: a memoised value is copied.
    fn resolve(&mut self, slot: Slot) -> Result<Summary, Stop> {
        let summary = self.summary(slot)?;
        if let Slot::Ref(_) = slot {
            self.materialised += summary.own;
        }
        Ok(summary)
    }

    /// Pushes a container holding `items`.
    fn push_container(&mut self, items: &[Slot]) -> Result<(), Stop> {
        let mut container = Summary {
            own: NODE,
            expanded: NODE,
            depth: 1,
        };
        self.materialised += NODE;
        self.add_items(&mut container, items)?;
        self.stack.push(Slot::Value(container));
        Ok(())
    }

    /// Adds `items` to the container on top of the stack.
    fn extend_top(&mut self, items: &[Slot]) -> Result<(), Stop> {
        if self.stack.len() <= self.mark_floor() {
            return Err(Stop::Malformed);
        }
        let top = *self.stack.last().ok_or(Stop::Malformed)?;
        let mut container = self.summary(top)?;
        self.add_items(&mut container, items)?;
        match top {
            Slot::Value(_) => {
                if let Some(last) = self.stack.last_mut() {
                    *last = Slot::Value(container);
                }
            }
            Slot::Ref(id) => {
                let memo = self.memo.get_mut(&id).ok_or(Stop::Malformed)?;
                if memo.referenced {
                    return Err(Breach::SharedMutation.into());
                }
                memo.summary = container;
            }
        }
        Ok(())
    }

    /// Accounts for `items` moving into `container`.
    fn add_items(&self, container: &mut Summary, items: &[Slot]) -> Result<(), Stop> {
        for &item in items {
            let summary = self.summary(item)?;
            container.own += match item {
                Slot::Value(_) => summary.own,
                Slot::Ref(_) => NODE,
            };
            container.expanded = container.expanded.saturating_add(summary.expanded);
            container.depth = container.depth.max(summary.depth + 1);
        }
        if container.depth > MAX_DEPTH {
            return Err(Breach::TooDeep.into());
        }
        if container.expanded > self.budget {
            return Err(Breach::TooLarge {
                budget: self.budget,
            }
            .into());
        }
        Ok(())
    }

    /// Moves the top of the stack into memo slot `slot` and leaves a reference in its place.
    fn memoize(&mut self, slot: u32) -> Result<(), Stop> {
        let top = self.pop()?;
        let summary = self.resolve(top)?;
        if self.memo.contains_key(&slot) {
            return Err(Breach::MemoReused { slot }.into());
        }
        self.memo.insert(
            slot,
            Memo {
                summary,
                referenced: false,
            },
        );
        self.stack.push(Slot::Ref(slot));
        Ok(())
    }

    /// Pushes a reference to memo slot `slot`.
    fn get(&mut self, slot: u32) -> Result<(), Stop> {
        let memo = self.memo.get_mut(&slot).ok_or(Stop::Malformed)?;
        memo.referenced = true;
        self.materialised += NODE;
        self.stack.push(Slot::Ref(slot));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Protocol 3's header.
    const HEADER: &[u8] = b"\x80\x03";

    fn pickle(body: &[u8]) -> Vec<u8> {
        [HEADER, body, b"."].concat()
    }

    /// Lists nested `depth` deep: `[[[...]]]`.
    fn nested(depth: usize) -> Vec<u8> {
        let mut body = vec![b']'; depth];
        body.extend(std::iter::repeat_n(b'a', depth - 1));
        pickle(&body)
    }

    /// A list of 1,000 Nones in memo slot 0, then `levels` lists each holding ten references
    /// to the one before: 1,000 × 10^levels elements once expanded.
    fn memo_bomb(levels: u8) -> Vec<u8> {
        let mut body = b"](".to_vec();
        body.extend([b'N'; 1000]);
        body.extend(b"eq\x00");
        for level in 1..=levels {
            body.extend(b"(");
            for _ in 0..10 {
                body.extend([b'h', level - 1]);
            }
            body.extend([b'l', b'q', level]);
        }
        pickle(&body)
    }

    #[test]
    fn honest_pickles_pass() {
        assert_eq!(check(&nested(MAX_DEPTH as usize)), Ok(()));
        assert_eq!(check(&memo_bomb(2)), Ok(()));
        // A list of 100,000 integers.
        let mut body = b"](".to_vec();
        for i in 0..100_000u32 {
            body.push(b'J');
            body.extend(i.to_le_bytes());
        }
        body.push(b'e');
        assert_eq!(check(&pickle(&body)), Ok(()));
    }

    #[test]
    fn deep_nesting_is_refused_at_the_first_level_too_many() {
        let bytes = nested(MAX_DEPTH as usize + 1);
        let (offset, breach) = check(&bytes).unwrap_err();
        assert_eq!(breach, Breach::TooDeep);
        // The appends run innermost first; the one making level 65 is the 64th.
        assert_eq!(offset, HEADER.len() + MAX_DEPTH as usize + 1 + 63);
        let marks = pickle(&[b'('; 10_000]);
        assert_eq!(check(&marks).unwrap_err(), (2 + 64, Breach::TooDeep));
    }

    #[test]
    fn deep_nesting_through_memo_references_is_refused() {
        // [] memoised, then [ref] memoised, and so on: one level per seven bytes.
        let mut body = b"]q\x00".to_vec();
        for level in 1..=200u32 {
            body.extend(b"]");
            body.push(b'j');
            body.extend((level - 1).to_le_bytes());
            body.extend(b"a");
            body.push(b'r');
            body.extend(level.to_le_bytes());
        }
        let (_, breach) = check(&pickle(&body)).unwrap_err();
        assert_eq!(breach, Breach::TooDeep);
    }

    #[test]
    fn memo_reuse_bombs_are_refused() {
        let bytes = memo_bomb(6);
        assert!(bytes.len() < 1200, "{}", bytes.len());
        let (_, breach) = check(&bytes).unwrap_err();
        assert_eq!(
            breach,
            Breach::TooLarge {
                budget: budget(bytes.len())
            }
        );
        // Copies made while decoding count too: DUP of a memoised million-element list.
        let mut body = b"](".to_vec();
        body.extend([b'N'; 20_000]);
        body.extend(b"eq\x00");
        body.extend([b'2'; 20_000]);
        let (_, breach) = check(&pickle(&body)).unwrap_err();
        assert!(matches!(breach, Breach::TooLarge { .. }));
    }

    #[test]
    fn calls_that_copy_memoised_arguments_count_the_copies() {
        // A memoised list of 20,000 Nones, then 200 times `set(ref)`: serde-pickle copies the
        // whole list into each call's arguments, about 200 times the list in all, from 24 KB.
        let mut body = b"](".to_vec();
        body.extend([b'N'; 20_000]);
        body.extend(b"eq\x00");
        for _ in 0..200 {
            body.extend(b"cbuiltins\nset\nh\x00\x85R");
        }
        let bytes = pickle(&body);
        assert!(bytes.len() < 25_000, "{}", bytes.len());
        let (_, breach) = check(&bytes).unwrap_err();
        assert!(matches!(breach, Breach::TooLarge { .. }), "{breach:?}");
        // One such call is what an honest file makes.
        let mut one = b"](".to_vec();
        one.extend([b'N'; 20_000]);
        one.extend(b"eq\x00cbuiltins\nset\nh\x00\x85R");
        assert_eq!(check(&pickle(&one)), Ok(()));
    }

    #[test]
    fn shared_mutation_and_memo_reuse_are_refused() {
        // l = []; memo 0; take a reference; append to it.
        let shared = pickle(b"]q\x00h\x00Na0");
        assert_eq!(check(&shared).unwrap_err(), (8, Breach::SharedMutation));
        let reused = pickle(b"]q\x00]q\x00");
        assert_eq!(
            check(&reused).unwrap_err(),
            (6, Breach::MemoReused { slot: 0 })
        );
    }

    #[test]
    fn malformed_streams_are_left_to_the_decoder() {
        for bytes in [
            &b""[..],
            b"\x80",
            b"]a",
            b"(0",
            b"X\xff\xff\xff\xff",
            b"h\x05",
            b"\xff",
        ] {
            assert_eq!(check(bytes), Ok(()), "{bytes:?}");
        }
    }
}
