// Reads a ros2-profile MCAP file the way Foxglove does and prints, per topic, what a test
// compares with the Python readers: schema name, message count, the count in the file's
// summary statistics, and a digest of every decoded message in log-time order.
// Numbers are canonicalized as the hex bytes of their IEEE double, so that the three readers'
// different number formatting cannot differ where the values agree.
import { createHash } from "node:crypto";
import { open } from "node:fs/promises";

import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";

function canonical(value) {
  if (typeof value === "number" || typeof value === "bigint") {
    const view = new DataView(new ArrayBuffer(8));
    view.setFloat64(0, Number(value), true);
    return "f" + Buffer.from(view.buffer).toString("hex");
  }
  if (typeof value === "string" || typeof value === "boolean") return value;
  if (ArrayBuffer.isView(value)) return Array.from(value, canonical);
  if (Array.isArray(value)) return value.map(canonical);
  const out = {};
  for (const key of Object.keys(value).sort()) out[key] = canonical(value[key]);
  return out;
}

const [path] = process.argv.slice(2);
const handle = await open(path, "r");
const reader = await McapIndexedReader.Initialize({
  readable: new FileHandleReadable(handle),
  decompressHandlers: await loadDecompressHandlers(),
});
const decoders = new Map();
const topics = {};
for (const [id, channel] of reader.channelsById) {
  const schema = reader.schemasById.get(channel.schemaId);
  const definitions = parse(new TextDecoder().decode(schema.data), { ros2: true });
  decoders.set(id, new MessageReader(definitions));
  topics[channel.topic] = {
    schema: schema.name,
    count: 0,
    summary_count: Number(reader.statistics.channelMessageCounts.get(id) ?? 0n),
    digest: createHash("sha256"),
    first: null,
  };
}
for await (const message of reader.readMessages()) {
  const channel = reader.channelsById.get(message.channelId);
  const entry = topics[channel.topic];
  const decoded = canonical(decoders.get(message.channelId).readMessage(message.data));
  const text = JSON.stringify(decoded);
  entry.digest.update(text + "\n");
  entry.first ??= decoded;
  entry.count += 1;
}
await handle.close();
for (const entry of Object.values(topics)) entry.digest = entry.digest.digest("hex");
process.stdout.write(JSON.stringify(topics));
