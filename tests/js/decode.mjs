// Decode every message of MCAP files the way Foxglove does, and report per topic as JSON.
//
// usage: node decode.mjs [--values] FILE.mcap [FILE.mcap ...]
//
// Foxglove reads a ROS 2 bag with these libraries: @mcap/core for the file,
// @foxglove/rosmsg's parse(schema, { ros2: true }) for a "ros2msg" schema and
// @foxglove/rosmsg2-serialization's MessageReader for the CDR payload
// (zstd and lz4 chunks are inflated with fzstd and lz4js). A schema that does
// not parse makes every message of its channels fail, with the parser's error.
//
// Output (stdout, one JSON object):
//   { files: [{ path, messages }],
//     schemas: { name: { encoding, ok, error } },
//     topics: { topic: { type, decoded, failed, errors: [first 3], first: <first message>,
//                        values: [every decoded message, with --values] } } }
// Decoded messages are plain JSON: int64 as a number when it is exactly representable
// (else a decimal string), typed arrays as arrays, NaN and infinities as null.
import { readFileSync } from "node:fs";

import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import { McapStreamReader } from "@mcap/core";
import { decompress as zstdDecompress } from "fzstd";
import lz4 from "lz4js";

const decompressHandlers = {
  zstd: (data, size) => zstdDecompress(data, new Uint8Array(Number(size))),
  lz4: (data, size) => Uint8Array.from(lz4.decompress(data, Number(size))),
};

function plain(value) {
  if (typeof value === "bigint") {
    return Number.isSafeInteger(Number(value)) ? Number(value) : value.toString();
  }
  if (ArrayBuffer.isView(value)) {
    return Array.from(value, plain);
  }
  if (Array.isArray(value)) {
    return value.map(plain);
  }
  if (typeof value === "number" && !Number.isFinite(value)) {
    return null;
  }
  if (value !== null && typeof value === "object") {
    return Object.fromEntries(Object.entries(value).map(([k, v]) => [k, plain(v)]));
  }
  return value;
}

const args = process.argv.slice(2);
const withValues = args.includes("--values");
const report = { files: [], schemas: {}, topics: {} };

for (const path of args.filter((a) => a !== "--values")) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(readFileSync(path));
  const schemas = new Map();   // schema id -> { name, messageReader | error }
  const channels = new Map();  // channel id -> { topic, schema }
  let messages = 0;
  for (let record; (record = reader.nextRecord()) !== undefined; ) {
    if (record.type === "Schema") {
      const entry = { name: record.name, messageReader: undefined, error: undefined };
      try {
        if (record.encoding !== "ros2msg") {
          throw new Error(`schema encoding ${record.encoding}, not ros2msg`);
        }
        const text = new TextDecoder().decode(record.data);
        entry.messageReader = new MessageReader(parse(text, { ros2: true }));
      } catch (err) {
        entry.error = String(err && err.message ? err.message : err);
      }
      schemas.set(record.id, entry);
      report.schemas[record.name] = {
        encoding: record.encoding, ok: entry.error === undefined, error: entry.error ?? null,
      };
    } else if (record.type === "Channel") {
      channels.set(record.id, { topic: record.topic, schema: schemas.get(record.schemaId) });
    } else if (record.type === "Message") {
      messages += 1;
      const channel = channels.get(record.channelId);
      const topic = channel ? channel.topic : `<channel ${record.channelId}>`;
      const t = (report.topics[topic] ??= {
        type: channel?.schema?.name ?? null, decoded: 0, failed: 0, errors: [], first: null,
        ...(withValues ? { values: [] } : {}),
      });
      try {
        if (!channel || !channel.schema) {
          throw new Error("message on a channel without a schema");
        }
        if (!channel.schema.messageReader) {
          throw new Error(channel.schema.error);
        }
        const msg = channel.schema.messageReader.readMessage(record.data);
        if (t.decoded === 0) {
          t.first = plain(msg);
        }
        if (withValues) {
          t.values.push(plain(msg));
        }
        t.decoded += 1;
      } catch (err) {
        t.failed += 1;
        if (t.errors.length < 3) {
          t.errors.push(String(err && err.message ? err.message : err));
        }
      }
    }
  }
  if (!reader.done()) {
    throw new Error(`${path}: the MCAP stream ended before its closing magic`);
  }
  report.files.push({ path, messages });
}

process.stdout.write(JSON.stringify(report) + "\n");
