// Read an aoi-trace MCAP log with the reference TypeScript MCAP library (@mcap/core), the way a
// non-Python consumer would, and print what it found as one JSON object on stdout.
//
// usage: node read_mcap.mjs FILE.mcap [--all]
//
// The indexed reader checks the summary CRC when it opens the file and every chunk's CRC while
// reading; the stream reader then walks the whole file front to back (chunk CRCs again, and the
// record structure of the data section). Messages are decoded with protobufjs from the
// FileDescriptorSet stored as each channel's schema. Without --all only the first and last
// decoded message of each topic are printed.

import { open } from "node:fs/promises";
import { readFile } from "node:fs/promises";

import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { decompress as zstdDecompress } from "fzstd";
import lz4 from "lz4js";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor.js";

const decompressHandlers = {
  zstd: (data, size) => zstdDecompress(data, new Uint8Array(Number(size))),
  lz4: (data, size) => {
    const out = lz4.decompress(data, Number(size));
    return out.length === Number(size) ? out : out.subarray(0, Number(size));
  },
};

// 64-bit integers are printed as decimal strings: JSON numbers would lose precision.
const toJson = (value) =>
  JSON.stringify(value, (_key, v) => (typeof v === "bigint" ? v.toString() : v));

function decoderFor(schema) {
  const set = descriptor.FileDescriptorSet.decode(schema.data);
  // keepCase: the contract's snake_case field names, not protobufjs's camelCase default.
  const root = protobuf.Root.fromDescriptor(set, { keepCase: true });
  const type = root.lookupType(schema.name);
  return (data) =>
    type.toObject(type.decode(data), { longs: String, defaults: true, arrays: true });
}

async function main() {
  const args = process.argv.slice(2);
  const path = args.find((a) => !a.startsWith("--"));
  const all = args.includes("--all");
  if (!path) {
    process.stderr.write("usage: node read_mcap.mjs FILE.mcap [--all]\n");
    process.exit(2);
  }

  const handle = await open(path, "r");
  const out = { topics: {}, messages: {}, first: {}, last: {} };
  try {
    const reader = await McapIndexedReader.Initialize({
      readable: new FileHandleReadable(handle),
      decompressHandlers,
    });
    out.header = { profile: reader.header.profile, library: reader.header.library };
    out.data_section_crc = reader.dataSectionCrc ?? 0;
    out.chunk_count = reader.chunkIndexes.length;
    out.schemas = [...reader.schemasById.values()].map((s) => ({
      id: s.id,
      name: s.name,
      encoding: s.encoding,
    }));
    out.channels = [...reader.channelsById.values()].map((c) => ({
      id: c.id,
      topic: c.topic,
      message_encoding: c.messageEncoding,
      schema_id: c.schemaId,
    }));
    const stats = reader.statistics;
    if (stats) {
      out.statistics = {
        message_count: stats.messageCount,
        chunk_count: stats.chunkCount,
        metadata_count: stats.metadataCount,
        message_start_time: stats.messageStartTime,
        message_end_time: stats.messageEndTime,
        channel_message_counts: Object.fromEntries(
          [...stats.channelMessageCounts].map(([id, n]) => [reader.channelsById.get(id).topic, n]),
        ),
      };
    }
    out.metadata = {};
    for await (const m of reader.readMetadata()) {
      out.metadata[m.name] = Object.fromEntries(m.metadata);
    }

    const decoders = new Map();
    for await (const msg of reader.readMessages({ validateCrcs: true })) {
      const channel = reader.channelsById.get(msg.channelId);
      if (!decoders.has(msg.channelId)) {
        decoders.set(msg.channelId, decoderFor(reader.schemasById.get(channel.schemaId)));
      }
      const row = {
        log_time: msg.logTime,
        publish_time: msg.publishTime,
        sequence: msg.sequence,
        ...decoders.get(msg.channelId)(msg.data),
      };
      const topic = channel.topic;
      out.topics[topic] = (out.topics[topic] ?? 0) + 1;
      if (all) (out.messages[topic] ??= []).push(row);
      out.first[topic] ??= row;
      out.last[topic] = row;
    }
  } finally {
    await handle.close();
  }
  if (!all) delete out.messages;

  // Front-to-back pass over the same bytes.
  const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  stream.append(await readFile(path));
  const streamTopics = {};
  const channels = new Map();
  let record;
  while ((record = stream.nextRecord())) {
    if (record.type === "Channel") channels.set(record.id, record.topic);
    if (record.type === "Message") {
      const topic = channels.get(record.channelId);
      streamTopics[topic] = (streamTopics[topic] ?? 0) + 1;
    }
  }
  if (!stream.done()) throw new Error("the stream reader did not reach the end of the file");
  out.stream_topics = streamTopics;

  process.stdout.write(toJson(out) + "\n");
}

main().catch((err) => {
  process.stderr.write(`read_mcap.mjs: ${err?.stack ?? err}\n`);
  process.exit(1);
});
