// Text kernels as the SPICE kernel-pool rules read them (NAIF "Kernel Required Reading"):
// assignments only between `\begindata` and `\begintext`, values separated by blanks or commas,
// vectors in parentheses over any number of lines, strings in single quotes ('' is a quote),
// Fortran D exponents, `@` dates, `+=` appending.
#include "lidar/spice/pool.hpp"

#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "lidar/errors.hpp"

namespace xcal::lidar::spice {
namespace {

struct Token {
  enum Kind { kWord, kString, kEquals, kPlusEquals, kOpen, kClose } kind;
  std::string text;
  int line;
};

std::string trim(const std::string& s) {
  std::size_t b = 0, e = s.size();
  while (b < e && std::isspace(static_cast<unsigned char>(s[b]))) ++b;
  while (e > b && std::isspace(static_cast<unsigned char>(s[e - 1]))) --e;
  return s.substr(b, e - b);
}

std::string upper(std::string s) {
  for (char& c : s) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  return s;
}

// Splits one data line into tokens; `open_string` carries nothing across lines (SPICE strings
// end on their line; longer ones use the continuation marker).
void tokenize_line(const std::string& line, int line_no, const std::string& source,
                   std::vector<Token>* out) {
  std::size_t i = 0;
  while (i < line.size()) {
    const char c = line[i];
    if (std::isspace(static_cast<unsigned char>(c)) || c == ',') {
      ++i;
    } else if (c == '(') {
      out->push_back({Token::kOpen, "(", line_no});
      ++i;
    } else if (c == ')') {
      out->push_back({Token::kClose, ")", line_no});
      ++i;
    } else if (c == '=') {
      out->push_back({Token::kEquals, "=", line_no});
      ++i;
    } else if (c == '+' && i + 1 < line.size() && line[i + 1] == '=') {
      out->push_back({Token::kPlusEquals, "+=", line_no});
      i += 2;
    } else if (c == '\'') {
      std::string value;
      ++i;
      bool closed = false;
      while (i < line.size()) {
        if (line[i] == '\'') {
          if (i + 1 < line.size() && line[i + 1] == '\'') {
            value += '\'';
            i += 2;
            continue;
          }
          closed = true;
          ++i;
          break;
        }
        value += line[i++];
      }
      if (!closed) {
        throw InputError(source, "line " + std::to_string(line_no),
                         "unterminated string (a quoted value must end on its line; continue "
                         "long strings with '//' at the end of an element)");
      }
      out->push_back({Token::kString, value, line_no});
    } else {
      std::size_t j = i;
      while (j < line.size() && !std::isspace(static_cast<unsigned char>(line[j])) &&
             line[j] != ',' && line[j] != '(' && line[j] != ')' && line[j] != '=' &&
             line[j] != '\'' && !(line[j] == '+' && j + 1 < line.size() && line[j + 1] == '=')) {
        ++j;
      }
      out->push_back({Token::kWord, line.substr(i, j - i), line_no});
      i = j;
    }
  }
}

bool parse_number(const std::string& word, double* value) {
  std::string s = word;
  for (char& c : s)
    if (c == 'D' || c == 'd') c = 'E';
  if (s.empty()) return false;
  char* end = nullptr;
  *value = std::strtod(s.c_str(), &end);
  return end == s.c_str() + s.size();
}

int month_from_name(const std::string& name) {
  static const char* kNames[12] = {"JAN", "FEB", "MAR", "APR", "MAY", "JUN",
                                   "JUL", "AUG", "SEP", "OCT", "NOV", "DEC"};
  const std::string u = upper(name);
  if (u.size() < 3) return 0;
  for (int m = 0; m < 12; ++m)
    if (u.compare(0, 3, kNames[m]) == 0) return m + 1;
  return 0;
}

// The tokens of the text's data sections (between \begindata and \begintext).
std::vector<Token> data_tokens(const std::string& text, const std::string& source) {
  std::vector<Token> tokens;
  bool in_data = false;
  std::istringstream lines(text);
  std::string line;
  int line_no = 0;
  while (std::getline(lines, line)) {
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const std::string t = trim(line);
    if (t == "\\begindata") {
      in_data = true;
      continue;
    }
    if (t == "\\begintext") {
      in_data = false;
      continue;
    }
    if (in_data) tokenize_line(line, line_no, source, &tokens);
  }
  return tokens;
}

std::string where(int line) { return "line " + std::to_string(line); }

// The value tokens of variable `name` from tokens[*i] on (one value, or a parenthesised list);
// *i is left after them.
std::vector<const Token*> value_tokens(const std::vector<Token>& tokens, std::size_t* i,
                                       const Token& name, const std::string& source) {
  std::vector<const Token*> values;
  if (*i < tokens.size() && tokens[*i].kind == Token::kOpen) {
    ++*i;
    while (*i < tokens.size() && tokens[*i].kind != Token::kClose) {
      if (tokens[*i].kind != Token::kWord && tokens[*i].kind != Token::kString) {
        throw InputError(source, where(tokens[*i].line),
                         "unexpected '" + tokens[*i].text + "' in the values of " + name.text);
      }
      values.push_back(&tokens[(*i)++]);
    }
    if (*i >= tokens.size()) {
      throw InputError(source, where(name.line),
                       "the values of " + name.text + " have no closing ')'");
    }
    ++*i;
  } else if (*i < tokens.size() &&
             (tokens[*i].kind == Token::kWord || tokens[*i].kind == Token::kString)) {
    values.push_back(&tokens[(*i)++]);
  } else {
    throw InputError(source, where(name.line), "variable " + name.text + " has no value");
  }
  if (values.empty()) {
    throw InputError(source, where(name.line), "variable " + name.text + " has no values");
  }
  return values;
}

// The variable the values give: all strings or all numbers (@dates as ET seconds).
PoolVariable parse_values(const std::vector<const Token*>& values, const Token& name,
                          const std::string& source) {
  PoolVariable parsed;
  parsed.is_string = values.front()->kind == Token::kString;
  parsed.file = source;
  parsed.line = name.line;
  for (const Token* v : values) {
    if ((v->kind == Token::kString) != parsed.is_string) {
      throw InputError(source, where(v->line),
                       "variable " + name.text + " mixes strings and numbers");
    }
    if (parsed.is_string) {
      parsed.strings.push_back(v->text);
      continue;
    }
    double number = 0.0;
    if (!v->text.empty() && v->text[0] == '@') {
      if (!parse_pool_date(v->text.substr(1), &number)) {
        throw InputError(source, where(v->line),
                         "bad date '" + v->text + "' in the values of " + name.text);
      }
    } else if (!parse_number(v->text, &number)) {
      throw InputError(source, where(v->line),
                       "'" + v->text + "' in the values of " + name.text + " is not a number");
    }
    parsed.numbers.push_back(number);
  }
  return parsed;
}

}  // namespace

long long days_from_2000(long long y, int m, int d) {
  // H. Hinnant's days_from_civil, shifted to the 2000-01-01 epoch (10957 days after 1970).
  y -= m <= 2;
  const long long era = (y >= 0 ? y : y - 399) / 400;
  const long long yoe = y - era * 400;
  const long long doy = (153 * (m + (m > 2 ? -3 : 9)) + 2) / 5 + d - 1;
  const long long doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
  return era * 146097 + doe - 719468 - 10957;
}

void date_from_days_2000(long long days, int* year, int* month, int* day) {
  const long long z = days + 10957 + 719468;
  const long long era = (z >= 0 ? z : z - 146096) / 146097;
  const long long doe = z - era * 146097;
  const long long yoe = (doe - doe / 1460 + doe / 36524 - doe / 146096) / 365;
  const long long doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
  const long long mp = (5 * doy + 2) / 153;
  *day = static_cast<int>(doy - (153 * mp + 2) / 5 + 1);
  *month = static_cast<int>(mp < 10 ? mp + 3 : mp - 9);
  *year = static_cast<int>(yoe + era * 400 + (*month <= 2));
}

bool parse_pool_date(const std::string& text, double* formal_s) {
  // YEAR-MONTH-DAY with MONTH a number or a name, then optionally [/T ]hh:mm[:ss[.fff]].
  std::string s = text;
  std::size_t pos = 0;
  auto read_int = [&](long long* v) {
    std::size_t b = pos;
    while (pos < s.size() && std::isdigit(static_cast<unsigned char>(s[pos]))) ++pos;
    if (pos == b || pos - b > 9) return false;
    *v = std::atoll(s.substr(b, pos - b).c_str());
    return true;
  };
  long long year = 0, day = 0, hour = 0, minute = 0;
  int month = 0;
  if (!read_int(&year) || pos >= s.size() || s[pos] != '-') return false;
  ++pos;
  if (pos < s.size() && std::isalpha(static_cast<unsigned char>(s[pos]))) {
    std::size_t b = pos;
    while (pos < s.size() && std::isalpha(static_cast<unsigned char>(s[pos]))) ++pos;
    month = month_from_name(s.substr(b, pos - b));
  } else {
    long long m = 0;
    if (!read_int(&m)) return false;
    month = static_cast<int>(m);
  }
  if (month < 1 || month > 12 || pos >= s.size() || s[pos] != '-') return false;
  ++pos;
  if (!read_int(&day) || day < 1 || day > 31) return false;
  double second = 0.0;
  if (pos < s.size()) {
    if (s[pos] != '/' && s[pos] != 'T' && s[pos] != '-') return false;
    ++pos;
    if (!read_int(&hour) || pos >= s.size() || s[pos] != ':') return false;
    ++pos;
    if (!read_int(&minute)) return false;
    if (pos < s.size()) {
      if (s[pos] != ':') return false;
      ++pos;
      double sec = 0.0;
      if (!parse_number(s.substr(pos), &sec)) return false;
      second = sec;
      pos = s.size();
    }
  }
  if (hour > 23 || minute > 59 || !(second >= 0.0 && second < 61.0)) return false;
  const long long whole = days_from_2000(year, month, static_cast<int>(day)) * 86400 - 43200 +
                          hour * 3600 + minute * 60;
  *formal_s = static_cast<double>(whole) + second;
  return true;
}

void KernelPool::load_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path, "", "cannot open the text kernel");
  std::ostringstream text;
  text << in.rdbuf();
  load_text(text.str(), path);
}

void KernelPool::load_text(const std::string& text, const std::string& source) {
  const std::vector<Token> tokens = data_tokens(text, source);
  std::size_t i = 0;
  while (i < tokens.size()) {
    const Token& name = tokens[i];
    if (name.kind != Token::kWord) {
      throw InputError(source, where(name.line),
                       "expected a variable name, found '" + name.text + "'");
    }
    if (i + 1 >= tokens.size() ||
        (tokens[i + 1].kind != Token::kEquals && tokens[i + 1].kind != Token::kPlusEquals)) {
      throw InputError(source, where(name.line),
                       "variable " + name.text + " is not followed by '=' or '+='");
    }
    const bool append = tokens[i + 1].kind == Token::kPlusEquals;
    i += 2;
    PoolVariable parsed = parse_values(value_tokens(tokens, &i, name, source), name, source);
    auto it = variables_.find(name.text);
    if (append && it != variables_.end()) {
      PoolVariable& old = it->second;
      if (old.is_string != parsed.is_string) {
        throw InputError(source, where(name.line),
                         "'+=' adds " + std::string(parsed.is_string ? "strings" : "numbers") +
                             " to " + name.text + ", which holds " +
                             (old.is_string ? "strings" : "numbers") + " (set in " + old.file +
                             " line " + std::to_string(old.line) + ")");
      }
      old.numbers.insert(old.numbers.end(), parsed.numbers.begin(), parsed.numbers.end());
      old.strings.insert(old.strings.end(), parsed.strings.begin(), parsed.strings.end());
      old.file = source;
      old.line = name.line;
    } else {
      variables_[name.text] = std::move(parsed);
    }
  }
}

const PoolVariable* KernelPool::find(const std::string& name) const {
  auto it = variables_.find(name);
  return it == variables_.end() ? nullptr : &it->second;
}

const std::vector<double>& KernelPool::numbers(const std::string& name,
                                               std::size_t min_count) const {
  const PoolVariable* v = find(name);
  if (v == nullptr) throw InputError("kernel pool", "variable " + name, "not set by any kernel");
  if (v->is_string || v->numbers.size() < min_count) {
    throw InputError(v->file, "line " + std::to_string(v->line) + ", variable " + name,
                     v->is_string ? "holds strings where numbers are needed"
                                  : "has " + std::to_string(v->numbers.size()) +
                                        " values, needs at least " + std::to_string(min_count));
  }
  return v->numbers;
}

const std::vector<std::string>& KernelPool::strings(const std::string& name,
                                                    std::size_t min_count) const {
  const PoolVariable* v = find(name);
  if (v == nullptr) throw InputError("kernel pool", "variable " + name, "not set by any kernel");
  if (!v->is_string || v->strings.size() < min_count) {
    throw InputError(v->file, "line " + std::to_string(v->line) + ", variable " + name,
                     !v->is_string ? "holds numbers where strings are needed"
                                   : "has " + std::to_string(v->strings.size()) +
                                         " values, needs at least " + std::to_string(min_count));
  }
  return v->strings;
}

std::vector<std::string> KernelPool::joined_strings(const std::string& name,
                                                    const std::string& marker) const {
  std::vector<std::string> out;
  std::string pending;
  bool continuing = false;
  for (const std::string& raw : strings(name)) {
    // Trailing blanks before the marker count as nothing (SPICE ignores them too).
    std::string s = raw;
    while (!s.empty() && s.back() == ' ') s.pop_back();
    const bool continued = !marker.empty() && s.size() >= marker.size() &&
                           s.compare(s.size() - marker.size(), marker.size(), marker) == 0;
    if (continued) s.erase(s.size() - marker.size());
    pending += continued ? s : raw;
    continuing = continued;
    if (!continued) {
      out.push_back(pending);
      pending.clear();
    }
  }
  if (continuing) out.push_back(pending);
  return out;
}

std::vector<std::string> KernelPool::names_with_prefix(const std::string& prefix) const {
  std::vector<std::string> out;
  for (auto it = variables_.lower_bound(prefix);
       it != variables_.end() && it->first.compare(0, prefix.size(), prefix) == 0; ++it) {
    out.push_back(it->first);
  }
  return out;
}

}  // namespace xcal::lidar::spice
