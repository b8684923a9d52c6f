// Validates every message of MCAP files against the official Foxglove schemas, with code
// nobody in subtrack wrote: @mcap/core reads the file (CRCs checked), the protobuf
// definitions are generated from @foxglove/schemas' own schema table (generateProto) and
// parsed by protobufjs, and each decoded message is checked with ajv against
// @foxglove/schemas' JSON Schemas. The schema a file embeds is compared with the
// official one field by field (name, number, type, label), so a stale copy fails.
//
// Usage: node validate.mjs FILE.mcap...   prints one JSON summary line per file to
// stdout; exit status 1 when any message or schema fails, 2 on a usage or read error.
import { createRequire } from "node:module";
import { readFileSync } from "node:fs";

const require = createRequire(import.meta.url);
const { McapStreamReader } = require("@mcap/core");
const fzstd = require("fzstd");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");
const Ajv = require("ajv");
const internal = require("@foxglove/schemas/internal");
const jsonschemas = require("@foxglove/schemas/jsonschema");

const MAX_ERRORS = 20;

// The official protobuf definitions, generated as Foxglove generates its .proto files.
function officialRoot() {
  const root = new protobuf.Root();
  for (const f of ["google/protobuf/timestamp.proto", "google/protobuf/duration.proto"]) {
    root.addJSON(protobuf.common.get(f).nested);
  }
  const enums = Object.values(internal.foxgloveEnumSchemas);
  for (const schema of Object.values(internal.foxgloveMessageSchemas)) {
    const nested = enums.filter((e) => e.parentSchemaName === schema.name);
    const text = internal.generateProto(schema, nested);
    protobuf.parse(text, root, { keepCase: true });
  }
  root.resolveAll();
  return root;
}

const OFFICIAL = officialRoot();
const ajv = new Ajv({ allErrors: true, strict: false });
const validators = new Map();

function jsonValidator(name, embedded) {
  const key = `${name}\u0000${embedded ?? ""}`;
  if (!validators.has(key)) {
    const short = name.startsWith("foxglove.") ? name.slice("foxglove.".length) : null;
    const schema = short != null ? jsonschemas[short] : JSON.parse(embedded);
    validators.set(key, schema == null ? null : ajv.compile(schema));
  }
  return validators.get(key);
}

// Protobuf's {seconds, nanos} as Foxglove's JSON {sec, nsec}.
function toFoxgloveJson(v) {
  if (Array.isArray(v)) return v.map(toFoxgloveJson);
  if (v != null && typeof v === "object") {
    const keys = Object.keys(v);
    if (keys.length === 2 && "seconds" in v && "nanos" in v) {
      return { sec: Number(v.seconds), nsec: v.nanos };
    }
    const out = {};
    for (const k of keys) out[k] = toFoxgloveJson(v[k]);
    return out;
  }
  return v;
}

function camel(name) {
  return name.replace(/_([a-z0-9])/g, (_, c) => c.toUpperCase());
}

// Differences between the embedded type and the official one (empty when they agree on
// every official field).
function compareTypes(embedded, official, seen = new Set()) {
  const problems = [];
  if (seen.has(official.fullName)) return problems;
  seen.add(official.fullName);
  for (const f of official.fieldsArray) {
    // protobufjs' fromDescriptor names fields in camelCase; the official root keeps case.
    const e = embedded.fields[f.name] ?? embedded.fields[camel(f.name)];
    if (e == null) {
      problems.push(`${official.fullName}.${f.name} missing`);
      continue;
    }
    e.resolve();
    f.resolve();
    const et = e.resolvedType ? e.resolvedType.fullName : e.type;
    const ot = f.resolvedType ? f.resolvedType.fullName : f.type;
    if (e.id !== f.id || et !== ot || e.repeated !== f.repeated) {
      problems.push(
        `${official.fullName}.${f.name}: ${e.id} ${et}${e.repeated ? "[]" : ""} vs official ${f.id} ${ot}${f.repeated ? "[]" : ""}`,
      );
    }
    if (f.resolvedType instanceof protobuf.Type && e.resolvedType instanceof protobuf.Type) {
      problems.push(...compareTypes(e.resolvedType, f.resolvedType, seen));
    }
  }
  return problems;
}

function checkProtobufSchema(schema) {
  const officialType = OFFICIAL.lookupType(schema.name);
  const set = descriptor.FileDescriptorSet.decode(schema.data);
  const root = protobuf.Root.fromDescriptor(set);
  root.resolveAll();
  const embeddedType = root.lookupType(schema.name);
  return { officialType, embeddedType, problems: compareTypes(embeddedType, officialType) };
}

function validateFile(path) {
  const summary = { file: path, messages: 0, by_schema: {}, encodings: {}, profile: null, errors: [], tf_edges: {}, frames: {} };
  const fail = (msg) => {
    if (summary.errors.length < MAX_ERRORS) summary.errors.push(msg);
    summary.failed = (summary.failed ?? 0) + 1;
  };
  const reader = new McapStreamReader({
    validateCrcs: true,
    decompressHandlers: { zstd: (data) => fzstd.decompress(data) },
  });
  reader.append(readFileSync(path));
  const schemas = new Map();
  const channels = new Map();
  const protoTypes = new Map();
  let rec;
  while ((rec = reader.nextRecord()) != null) {
    if (rec.type === "Header") summary.profile = rec.profile;
    else if (rec.type === "Schema") schemas.set(rec.id, rec);
    else if (rec.type === "Channel") {
      // The summary section repeats each channel: count it once.
      if (!channels.has(rec.id)) {
        summary.encodings[rec.messageEncoding] = (summary.encodings[rec.messageEncoding] ?? 0) + 1;
      }
      channels.set(rec.id, rec);
      const s = schemas.get(rec.schemaId);
      if (rec.messageEncoding === "protobuf") {
        if (s == null || s.encoding !== "protobuf") {
          fail(`${rec.topic}: protobuf channel without a protobuf schema`);
        } else if (!protoTypes.has(s.id)) {
          try {
            const t = checkProtobufSchema(s);
            for (const p of t.problems) fail(`${rec.topic} (${s.name}): ${p}`);
            protoTypes.set(s.id, t);
          } catch (e) {
            fail(`${rec.topic} (${s.name}): not an official Foxglove schema: ${e.message}`);
            protoTypes.set(s.id, null);
          }
        }
      }
    } else if (rec.type === "Message") {
      summary.messages += 1;
      const ch = channels.get(rec.channelId);
      const s = ch && schemas.get(ch.schemaId);
      const name = s ? s.name : "(none)";
      summary.by_schema[name] = (summary.by_schema[name] ?? 0) + 1;
      checkMessage(summary, ch, s, rec, fail, protoTypes);
    }
  }
  if (!reader.done()) fail("the file ends inside a record");
  return summary;
}

// The parent>child edges of FrameTransform(s) topics and the frames others use.
function recordFrames(summary, topic, name, obj) {
  const add = (key, v) => {
    const a = (summary[key][topic] ??= []);
    if (!a.includes(v)) a.push(v);
  };
  const tfs = name === "foxglove.FrameTransforms" ? obj.transforms : name === "foxglove.FrameTransform" ? [obj] : [];
  for (const t of tfs) add("tf_edges", `${t.parent_frame_id}>${t.child_frame_id}`);
  if (typeof obj.frame_id === "string") add("frames", obj.frame_id);
  for (const e of obj.entities ?? []) add("frames", e.frame_id);
}

function checkMessage(summary, ch, s, rec, fail, protoTypes) {
  const where = () => `${ch.topic} #${rec.sequence} at ${rec.logTime}`;
  let obj;
  if (ch.messageEncoding === "protobuf") {
    const t = protoTypes.get(s.id);
    if (t == null) return;
    try {
      const m = t.officialType.decode(rec.data);
      obj = t.officialType.toObject(m, { defaults: true, arrays: true, longs: Number, enums: Number, bytes: String });
    } catch (e) {
      fail(`${where()}: does not decode as the official ${s.name}: ${e.message}`);
      return;
    }
    obj = toFoxgloveJson(obj);
    recordFrames(summary, ch.topic, s.name, obj);
  } else if (ch.messageEncoding === "json") {
    try {
      obj = JSON.parse(new TextDecoder().decode(rec.data));
    } catch (e) {
      fail(`${where()}: not JSON: ${e.message}`);
      return;
    }
  } else {
    return; // cdr and others: checked by the ROS 2 peers (rosbags).
  }
  const v = jsonValidator(s.name, s.encoding === "jsonschema" ? new TextDecoder().decode(s.data) : null);
  if (v == null) {
    fail(`${where()}: no official schema named ${s.name}`);
  } else if (!v(obj)) {
    fail(`${where()} (${s.name}): ${ajv.errorsText(v.errors)}`);
  }
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error("usage: node validate.mjs FILE.mcap...");
  process.exit(2);
}
let bad = false;
for (const f of files) {
  let s;
  try {
    s = validateFile(f);
  } catch (e) {
    console.error(`${f}: ${e.message}`);
    process.exit(2);
  }
  console.log(JSON.stringify(s));
  if (s.errors.length > 0) bad = true;
}
process.exit(bad ? 1 : 0);
