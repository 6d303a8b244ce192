#!/usr/bin/env node
// Independent MCAP validation (Foxglove's TypeScript reader, not the Python writer's library):
// streams every record of each file, decompresses every zstd chunk and checks its CRC, and checks
// that the file ends with a data-end record and a footer, that the message count matches the chunk
// contents, and that messages appear in non-decreasing log time (what `mcap doctor
// --strict-message-order` checks; the Go CLI is not reachable from this machine's module proxy).
// Usage: node validate.js FILE.mcap [...]; exit 0 when every file is valid, 1 otherwise.
"use strict";
const fs = require("fs");
const { McapStreamReader } = require("@mcap/core");
const { decompress } = require("fzstd");

function validate(path) {
  const reader = new McapStreamReader({
    validateCrcs: true,
    decompressHandlers: { zstd: (buf, size) => { const out = decompress(buf); if (out.length !== Number(size)) throw new Error("zstd size mismatch"); return out; } },
  });
  reader.append(fs.readFileSync(path));
  const counts = { Message: 0, Schema: 0, Channel: 0, Footer: 0, Statistics: 0, DataEnd: 0 };
  let statsMessages = null;
  let lastLogTime = null;
  let outOfOrder = 0;
  for (let rec; (rec = reader.nextRecord()); ) {
    if (rec.type in counts) counts[rec.type] += 1;
    if (rec.type === "Statistics") statsMessages = Number(rec.messageCount);
    if (rec.type === "Message") {
      if (lastLogTime !== null && rec.logTime < lastLogTime) outOfOrder += 1;
      else lastLogTime = rec.logTime;
    }
  }
  if (!reader.done()) throw new Error("file ends before the footer (truncated)");
  if (counts.Footer !== 1) throw new Error("no footer record");
  if (counts.DataEnd !== 1) throw new Error("no data-end record");
  if (outOfOrder) throw new Error(`${outOfOrder} messages out of log-time order`);
  if (statsMessages !== null && statsMessages !== counts.Message)
    throw new Error(`statistics say ${statsMessages} messages, the chunks hold ${counts.Message}`);
  return counts;
}

let ok = true;
for (const path of process.argv.slice(2)) {
  try {
    const c = validate(path);
    console.log(`${path}: valid (${c.Message} messages, ${c.Channel} channels, ${c.Schema} schemas)`);
  } catch (err) {
    ok = false;
    console.log(`${path}: INVALID: ${err.message}`);
  }
}
process.exit(ok ? 0 : 1);
