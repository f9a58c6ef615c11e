/*
 * The recorder's two hottest loops, compiled: a datagram's frames made into their records, and
 * records appended to the MCAP chunk in progress. Their Python references, which are also the
 * fallback where this module was not built, are frame_datas_py (gcs/recording/recorder.py) and
 * append_messages_py (gcs/recording/mcap_writer.py); tests/gcs/recording/test_framerecords.py
 * checks that both give the same objects, byte for byte. SPEC §8 fixes what the records hold.
 *
 * frame_datas(items, by_vehicle, raw_cid, dumps, fallback)
 *     items: a list or tuple of (vehicle_sysid, frame) tuples, each frame with .data (its bytes) and
 *     .fields (its decoded fields dict). by_vehicle[vehicle_sysid][frame.data[5:10]] is the frame's
 *     channel entry (decoded channel id, raw record head, raw record middle, message name, tracked).
 *     Returns None if an entry is missing (nothing else happens: the caller adds the entries and
 *     calls again), else (channel ids, datas, tracked, single): per frame its decoded JSON
 *     (dumps(fields), or fallback(fields) when dumps raises TypeError) on its channel, then its
 *     /mavlink/raw record (head + seq + middle + base64 of the frame + '"}') on raw_cid; tracked is
 *     the flat list [sysid, name, fields, ...] of the frames whose entry is tracked; single whether
 *     every frame is one vehicle's.
 *
 * append_messages(parts, cids, lens, channels, channel_ids, datas, log_time, sequence)
 *     Appends one MCAP Message record per data to parts (opcode 0x05, record length, channel id,
 *     sequence, log time and publish time both log_time, all little-endian, then the data), the
 *     channel ids to cids and the data lengths to lens; sequence numbers sequence + 1, ... mod 2**32.
 *     Raises ValueError if the lists differ in length and KeyError (appending nothing) if a channel
 *     id is not in channels. Returns (last sequence number, bytes of data appended).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

static PyObject *str_data;
static PyObject *str_fields;

static const char B64[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

static char *write_base64(char *out, const unsigned char *in, Py_ssize_t n)
{
    Py_ssize_t i = 0;
    for (; i + 3 <= n; i += 3) {
        uint32_t v = ((uint32_t)in[i] << 16) | ((uint32_t)in[i + 1] << 8) | in[i + 2];
        *out++ = B64[(v >> 18) & 63];
        *out++ = B64[(v >> 12) & 63];
        *out++ = B64[(v >> 6) & 63];
        *out++ = B64[v & 63];
    }
    if (n - i == 1) {
        uint32_t v = (uint32_t)in[i] << 16;
        *out++ = B64[(v >> 18) & 63];
        *out++ = B64[(v >> 12) & 63];
        *out++ = '=';
        *out++ = '=';
    } else if (n - i == 2) {
        uint32_t v = ((uint32_t)in[i] << 16) | ((uint32_t)in[i + 1] << 8);
        *out++ = B64[(v >> 18) & 63];
        *out++ = B64[(v >> 12) & 63];
        *out++ = B64[(v >> 6) & 63];
        *out++ = '=';
    }
    return out;
}

/* The /mavlink/raw record of a frame: head + decimal seq + middle + base64(frame) + '"}'. */
static PyObject *raw_record(PyObject *head, PyObject *mid, const unsigned char *frame, Py_ssize_t n)
{
    char seq_text[4];
    int seq = frame[4];
    int k = 0;
    if (seq >= 100) seq_text[k++] = (char)('0' + seq / 100);
    if (seq >= 10) seq_text[k++] = (char)('0' + (seq / 10) % 10);
    seq_text[k++] = (char)('0' + seq % 10);
    Py_ssize_t nh = PyBytes_GET_SIZE(head), nm = PyBytes_GET_SIZE(mid);
    Py_ssize_t total = nh + k + nm + 4 * ((n + 2) / 3) + 2;
    PyObject *rec = PyBytes_FromStringAndSize(NULL, total);
    if (rec == NULL) return NULL;
    char *out = PyBytes_AS_STRING(rec);
    memcpy(out, PyBytes_AS_STRING(head), nh);
    out += nh;
    memcpy(out, seq_text, k);
    out += k;
    memcpy(out, PyBytes_AS_STRING(mid), nm);
    out += nm;
    out = write_base64(out, frame, n);
    out[0] = '"';
    out[1] = '}';
    return rec;
}

static PyObject *frame_datas(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "frame_datas(items, by_vehicle, raw_cid, dumps, fallback)");
        return NULL;
    }
    PyObject *by_vehicle = args[1], *raw_cid = args[2], *dumps = args[3], *fallback = args[4];
    if (!PyDict_Check(by_vehicle)) {
        PyErr_SetString(PyExc_TypeError, "by_vehicle must be a dict");
        return NULL;
    }
    PyObject *seq = PySequence_Fast(args[0], "items must be a sequence");
    if (seq == NULL) return NULL;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    PyObject **items = PySequence_Fast_ITEMS(seq);
    PyObject *cids = PyList_New(2 * n), *datas = PyList_New(2 * n), *tracked = PyList_New(0);
    PyObject *result = NULL, *last_sysid = NULL, *per = NULL;
    int single = 1;
    if (cids == NULL || datas == NULL || tracked == NULL) goto done;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *item = items[i];
        if (!PyTuple_Check(item) || PyTuple_GET_SIZE(item) != 2) {
            PyErr_SetString(PyExc_TypeError, "items must be (vehicle_sysid, frame) tuples");
            goto done;
        }
        PyObject *sysid = PyTuple_GET_ITEM(item, 0), *frame = PyTuple_GET_ITEM(item, 1);
        if (sysid != last_sysid) {
            if (last_sysid != NULL && single) {
                int ne = PyObject_RichCompareBool(sysid, last_sysid, Py_NE);
                if (ne < 0) goto done;
                if (ne) single = 0;
            }
            Py_CLEAR(per);
            per = Py_XNewRef(PyDict_GetItemWithError(by_vehicle, sysid));  /* held: dumps runs Python */
            if (per == NULL) {
                if (!PyErr_Occurred()) result = Py_NewRef(Py_None);
                goto done;
            }
            if (!PyDict_Check(per)) {
                PyErr_SetString(PyExc_TypeError, "by_vehicle's values must be dicts");
                goto done;
            }
            last_sysid = sysid;
        }
        PyObject *data = PyObject_GetAttr(frame, str_data);
        if (data == NULL) goto done;
        if (!PyBytes_Check(data) || PyBytes_GET_SIZE(data) < 10) {
            Py_DECREF(data);
            PyErr_SetString(PyExc_ValueError, "a frame's data must be the bytes of a MAVLink 2 frame");
            goto done;
        }
        const unsigned char *buf = (const unsigned char *)PyBytes_AS_STRING(data);
        PyObject *key = PyBytes_FromStringAndSize((const char *)buf + 5, 5);
        if (key == NULL) {
            Py_DECREF(data);
            goto done;
        }
        PyObject *entry = Py_XNewRef(PyDict_GetItemWithError(per, key));
        Py_DECREF(key);
        if (entry == NULL) {
            Py_DECREF(data);
            if (!PyErr_Occurred()) result = Py_NewRef(Py_None);
            goto done;
        }
        if (!PyTuple_Check(entry) || PyTuple_GET_SIZE(entry) != 5 || !PyBytes_Check(PyTuple_GET_ITEM(entry, 1)) ||
            !PyBytes_Check(PyTuple_GET_ITEM(entry, 2))) {
            Py_DECREF(data);
            Py_DECREF(entry);
            PyErr_SetString(PyExc_TypeError, "a channel entry must be (cid, raw head, raw middle, name, tracked)");
            goto done;
        }
        PyObject *fields = PyObject_GetAttr(frame, str_fields);
        if (fields == NULL) {
            Py_DECREF(data);
            Py_DECREF(entry);
            goto done;
        }
        PyObject *decoded = PyObject_CallOneArg(dumps, fields);
        if (decoded == NULL && PyErr_ExceptionMatches(PyExc_TypeError)) {
            PyErr_Clear();
            decoded = PyObject_CallOneArg(fallback, fields);
        }
        if (decoded == NULL) {
            Py_DECREF(data);
            Py_DECREF(fields);
            Py_DECREF(entry);
            goto done;
        }
        PyObject *raw = raw_record(PyTuple_GET_ITEM(entry, 1), PyTuple_GET_ITEM(entry, 2), buf, PyBytes_GET_SIZE(data));
        Py_DECREF(data);
        if (raw == NULL) {
            Py_DECREF(decoded);
            Py_DECREF(fields);
            Py_DECREF(entry);
            goto done;
        }
        PyList_SET_ITEM(cids, 2 * i, Py_NewRef(PyTuple_GET_ITEM(entry, 0)));
        PyList_SET_ITEM(cids, 2 * i + 1, Py_NewRef(raw_cid));
        PyList_SET_ITEM(datas, 2 * i, decoded);
        PyList_SET_ITEM(datas, 2 * i + 1, raw);
        int is_tracked = PyObject_IsTrue(PyTuple_GET_ITEM(entry, 4));
        if (is_tracked < 0 || (is_tracked && (PyList_Append(tracked, sysid) < 0 ||
                                              PyList_Append(tracked, PyTuple_GET_ITEM(entry, 3)) < 0 ||
                                              PyList_Append(tracked, fields) < 0))) {
            Py_DECREF(fields);
            Py_DECREF(entry);
            goto done;
        }
        Py_DECREF(fields);
        Py_DECREF(entry);
    }
    result = Py_BuildValue("(OOOO)", cids, datas, tracked, single ? Py_True : Py_False);
done:
    Py_XDECREF(per);
    Py_XDECREF(cids);
    Py_XDECREF(datas);
    Py_XDECREF(tracked);
    Py_DECREF(seq);
    return result;
}

static inline void put_le(char *out, uint64_t v, int nbytes)
{
    for (int b = 0; b < nbytes; b++) out[b] = (char)((v >> (8 * b)) & 0xFF);
}

#define OP_MESSAGE 0x05
#define MESSAGE_FIXED_LEN (2 + 4 + 8 + 8)
#define MESSAGE_RECORD_LEN (1 + 8 + MESSAGE_FIXED_LEN)

static PyObject *append_messages(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError,
                        "append_messages(parts, cids, lens, channels, channel_ids, datas, log_time, sequence)");
        return NULL;
    }
    PyObject *parts = args[0], *cids = args[1], *lens = args[2], *channels = args[3];
    if (!PyList_Check(parts) || !PyList_Check(cids) || !PyList_Check(lens)) {
        PyErr_SetString(PyExc_TypeError, "parts, cids and lens must be lists");
        return NULL;
    }
    unsigned long long log_time = PyLong_AsUnsignedLongLong(args[6]);
    if (log_time == (unsigned long long)-1 && PyErr_Occurred()) return NULL;
    unsigned long long sequence = PyLong_AsUnsignedLongLong(args[7]);
    if (sequence == (unsigned long long)-1 && PyErr_Occurred()) return NULL;
    PyObject *ids = PySequence_Fast(args[4], "channel_ids must be a sequence");
    if (ids == NULL) return NULL;
    PyObject *ds = PySequence_Fast(args[5], "datas must be a sequence");
    if (ds == NULL) {
        Py_DECREF(ids);
        return NULL;
    }
    PyObject *result = NULL;
    Py_ssize_t k = PySequence_Fast_GET_SIZE(ds);
    PyObject **id_items = PySequence_Fast_ITEMS(ids), **d_items = PySequence_Fast_ITEMS(ds);
    unsigned long long total = 0;
    uint16_t *cid_values = PyMem_Malloc((size_t)(k > 0 ? k : 1) * sizeof(uint16_t));
    if (cid_values == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    if (PySequence_Fast_GET_SIZE(ids) != k) {
        PyErr_Format(PyExc_ValueError, "%zd channel ids for %zd messages", PySequence_Fast_GET_SIZE(ids), k);
        goto done;
    }
    for (Py_ssize_t i = 0; i < k; i++) {  /* every channel known and every data bytes: or nothing */
        int known = PyDict_Contains(channels, id_items[i]);
        if (known < 0) goto done;
        if (!known) {
            PyObject *text = PyObject_Str(id_items[i]);
            if (text != NULL) {
                PyErr_Format(PyExc_KeyError, "MCAP channel %U is not registered", text);
                Py_DECREF(text);
            }
            goto done;
        }
        if (!PyBytes_Check(d_items[i])) {
            PyErr_SetString(PyExc_TypeError, "a message's data must be bytes");
            goto done;
        }
        unsigned long cid = PyLong_AsUnsignedLong(id_items[i]);
        if (cid == (unsigned long)-1 && PyErr_Occurred()) goto done;
        if (cid > 0xFFFF) {
            PyErr_Format(PyExc_OverflowError, "MCAP channel id %lu does not fit 16 bits", cid);
            goto done;
        }
        cid_values[i] = (uint16_t)cid;
    }
    for (Py_ssize_t i = 0; i < k; i++) {
        uint16_t cid = cid_values[i];
        Py_ssize_t n = PyBytes_GET_SIZE(d_items[i]);
        sequence = (sequence + 1) & 0xFFFFFFFFULL;
        PyObject *rec = PyBytes_FromStringAndSize(NULL, MESSAGE_RECORD_LEN + n);
        if (rec == NULL) goto done;
        char *out = PyBytes_AS_STRING(rec);
        out[0] = OP_MESSAGE;
        put_le(out + 1, (uint64_t)(MESSAGE_FIXED_LEN + n), 8);
        put_le(out + 9, cid, 2);
        put_le(out + 11, sequence, 4);
        put_le(out + 15, log_time, 8);
        put_le(out + 23, log_time, 8);
        memcpy(out + MESSAGE_RECORD_LEN, PyBytes_AS_STRING(d_items[i]), n);
        PyObject *len_obj = PyLong_FromSsize_t(n);
        if (len_obj == NULL) {
            Py_DECREF(rec);
            goto done;
        }
        int failed = PyList_Append(parts, rec) < 0 || PyList_Append(cids, id_items[i]) < 0 ||
                     PyList_Append(lens, len_obj) < 0;
        Py_DECREF(rec);
        Py_DECREF(len_obj);
        if (failed) goto done;
        total += (unsigned long long)n;
    }
    result = Py_BuildValue("(KK)", sequence, total);
done:
    PyMem_Free(cid_values);
    Py_DECREF(ids);
    Py_DECREF(ds);
    return result;
}

static PyMethodDef methods[] = {
    {"frame_datas", (PyCFunction)(void (*)(void))frame_datas, METH_FASTCALL,
     "A datagram's frames as their records: (channel ids, datas, tracked, single), or None."},
    {"append_messages", (PyCFunction)(void (*)(void))append_messages, METH_FASTCALL,
     "Append MCAP Message records to a chunk's parts: (last sequence number, data bytes)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "gcs.recording._framerecords",
    "The recorder's frame records and MCAP message appends, compiled (references: frame_datas_py in "
    "gcs.recording.recorder, append_messages_py in gcs.recording.mcap_writer).",
    -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__framerecords(void)
{
    str_data = PyUnicode_InternFromString("data");
    str_fields = PyUnicode_InternFromString("fields");
    if (str_data == NULL || str_fields == NULL) return NULL;
    return PyModule_Create(&module);
}
